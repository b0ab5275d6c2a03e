"""The CLI's own exception root for bad command-line input."""


class UsageError(Exception):
    """Bad command-line input that argparse could not catch (exit code 2)."""
