"""The ``cslam`` command line: one parser, subcommands, errors mapped to exit codes in one place."""
