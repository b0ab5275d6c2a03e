"""Network namespaces for the partition test (tests/test_partition.py), as root.

``Net`` makes three namespaces hub/A/B joined by two veth pairs (unique names per run),
cuts the halves apart with blackhole routes and heals them; ``close`` deletes everything.
``can_make_namespaces`` says why not, if this machine cannot.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import time


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=10)


class Net:
    """Three namespaces hub/A/B joined by two veth pairs; ``close`` deletes everything."""

    def __init__(self) -> None:
        tag = f"{os.getpid() % 10000}{int(time.time() * 10) % 1000}"
        self.ns = {"H": f"csh{tag}", "A": f"csa{tag}", "B": f"csb{tag}"}
        self.made: list[str] = []
        self.links = {"A": (f"vha{tag}", f"vah{tag}"), "B": (f"vhb{tag}", f"vbh{tag}")}
        self.hub_ip = {"A": "10.231.1.1", "B": "10.231.2.1"}
        self.half_ip = {"A": "10.231.1.2", "B": "10.231.2.2"}
        self.subnet = {"A": "10.231.1.0/24", "B": "10.231.2.0/24"}

    def up(self) -> None:
        for name in self.ns.values():
            _ip("netns", "add", name)
            self.made.append(name)
            _ip("-n", name, "link", "set", "lo", "up")
        hub = self.ns["H"]
        for half in ("A", "B"):
            h_dev, x_dev = self.links[half]
            _ip("link", "add", h_dev, "type", "veth", "peer", "name", x_dev)
            _ip("link", "set", h_dev, "netns", hub)
            _ip("link", "set", x_dev, "netns", self.ns[half])
            _ip("-n", hub, "addr", "add", f"{self.hub_ip[half]}/24", "dev", h_dev)
            _ip("-n", self.ns[half], "addr", "add", f"{self.half_ip[half]}/24", "dev", x_dev)
            _ip("-n", hub, "link", "set", h_dev, "up")
            _ip("-n", self.ns[half], "link", "set", x_dev, "up")
            _ip("-n", self.ns[half], "route", "add", "default", "via", self.hub_ip[half])
        subprocess.run(["ip", "netns", "exec", hub, "sysctl", "-qw", "net.ipv4.ip_forward=1"],
                       check=True, timeout=10)

    def cut(self) -> None:
        _ip("-n", self.ns["A"], "route", "add", "blackhole", self.subnet["B"])
        _ip("-n", self.ns["B"], "route", "add", "blackhole", self.subnet["A"])

    def heal(self) -> None:
        _ip("-n", self.ns["A"], "route", "del", "blackhole", self.subnet["B"])
        _ip("-n", self.ns["B"], "route", "del", "blackhole", self.subnet["A"])

    def close(self) -> None:
        for name in self.made:
            _ip("netns", "del", name, check=False)
        for h_dev, x_dev in self.links.values():  # veths die with their namespace; be sure
            _ip("link", "del", h_dev, check=False)


def can_make_namespaces() -> str | None:
    if os.geteuid() != 0:
        return "needs root for ip netns"
    if shutil.which("ip") is None:
        return "no ip command"
    probe = f"csprobe{os.getpid() % 100000}"
    r = _ip("netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None
