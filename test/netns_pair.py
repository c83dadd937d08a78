"""Two "hosts" for a test or a bench: network namespaces joined by one veth pair, nothing else.

Each host is an unnamed network namespace (with its own mount namespace, so that its
/dev/shm is its own: Fast DDS's shared-memory transport cannot bypass the link) held open by
a holder process reading stdin. Nothing is named in /run/netns: when the holders exit (stdin
closed by `close`, or the test process dying) and the processes started inside have
exited, the kernel removes the namespaces and the veth pair with them. Addresses come from
10.231.0.0/30 and exist only inside these two namespaces; the caller's namespace gets no
interface and no address (the veth is created here and moved at once). Needs root (CAP_NET_ADMIN,
CAP_SYS_ADMIN); `ip`, `unshare`, `nsenter` and, for impairments, `tc` with sch_netem.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Sequence
from pathlib import Path

#: Address of each host on the link (/30: these two and nothing else).
ADDRESSES = {"a": "10.231.0.1", "b": "10.231.0.2"}
PREFIX = 30
#: The holder: loopback up, a private /dev/shm, then wait for stdin to close.
HOLDER = ("mount -t tmpfs -o mode=1777 tmpfs /dev/shm && ip link set lo up && echo ready && "
          "exec cat >/dev/null")


def _check(argv: Sequence[str]) -> str:
    res = subprocess.run(list(argv), capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: {res.stderr.strip() or res.returncode}")
    return res.stdout


class HostPair:
    """Hosts "a" and "b", each with lo and one end of a veth pair (``veth_a`` / ``veth_b``)."""

    def __init__(self) -> None:
        tag = os.getpid() % 100000
        self.veth = {"a": f"exoa{tag}", "b": f"exob{tag}"}
        self.holders: dict[str, subprocess.Popen] = {}
        try:
            for host in ("a", "b"):
                holder = subprocess.Popen(
                    ["unshare", "--net", "--mount", "--propagation", "private", "sh", "-c",
                     HOLDER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE, text=True)
                self.holders[host] = holder
                if holder.stdout.readline().strip() != "ready":
                    raise RuntimeError(f"host {host}: {holder.stderr.read().strip()}")
            _check(["ip", "link", "add", self.veth["a"], "type", "veth", "peer", "name",
                    self.veth["b"]])
            for host in ("a", "b"):
                _check(["ip", "link", "set", self.veth[host], "netns", str(self.pid(host))])
                self.ip(host, "addr", "add", f"{ADDRESSES[host]}/{PREFIX}", "dev",
                        self.veth[host])
                self.ip(host, "link", "set", self.veth[host], "up")
        except BaseException:
            self.close()
            raise

    def pid(self, host: str) -> int:
        """The holder's pid: its namespaces are the host's."""
        return self.holders[host].pid

    def inside(self, host: str, argv: Sequence[str], cwd: str | Path | None = None
               ) -> list[str]:
        """`argv` run inside `host` (network and mount namespace; exec, no fork), in `cwd`
        (default: this process's). Entering a mount namespace resets the root and the working
        directory: the holder's root (a chroot, as in the test VM) and `cwd` are set again.
        """
        return ["nsenter", "-t", str(self.pid(host)), "-n", "-m", "--root",
                f"--wd={cwd or os.getcwd()}", "--", *argv]

    def ip(self, host: str, *args: str) -> str:
        """`ip ARGS` inside `host`."""
        return _check(self.inside(host, ["ip", *args]))

    def set_link(self, up: bool) -> None:
        """Cable in or out: host a's end down takes the carrier of b's end with it."""
        self.ip("a", "link", "set", self.veth["a"], "up" if up else "down")

    def netem(self, spec: str | None) -> None:
        """`tc qdisc replace ... root netem SPEC` on both ends (both directions impaired);
        None: the link clean again (the root qdisc removed)."""
        for host in ("a", "b"):
            if spec is None:
                subprocess.run(self.inside(host, ["tc", "qdisc", "del", "dev", self.veth[host],
                                                  "root"]), capture_output=True, check=False)
            else:
                _check(self.inside(host, ["tc", "qdisc", "replace", "dev", self.veth[host],
                                          "root", "netem", *spec.split()]))

    def interfaces(self, host: str) -> list[str]:
        """The interface names in `host` (/proc/PID/net/dev is per network namespace)."""
        lines = Path(f"/proc/{self.pid(host)}/net/dev").read_text().splitlines()[2:]
        return sorted(line.split(":", 1)[0].strip() for line in lines)

    def packets(self, host: str) -> tuple[int, int]:
        """(received, sent) packets of `host`'s veth end."""
        for line in Path(f"/proc/{self.pid(host)}/net/dev").read_text().splitlines()[2:]:
            name, _, fields = line.partition(":")
            if name.strip() == self.veth[host]:
                numbers = fields.split()
                return int(numbers[1]), int(numbers[9])
        raise RuntimeError(f"no {self.veth[host]} in host {host}")

    def close(self) -> None:
        """Let the holders go: the namespaces (and the veth) vanish with their last process."""
        # A veth not moved yet (a failed start) would stay here: remove it.
        subprocess.run(["ip", "link", "del", self.veth["a"]], capture_output=True, check=False)
        for holder in self.holders.values():
            if holder.poll() is None:
                holder.stdin.close()
                try:
                    holder.wait(5)
                except subprocess.TimeoutExpired:
                    holder.kill()
                    holder.wait(5)
            for stream in (holder.stdout, holder.stderr):
                stream.close()
