#!/usr/bin/env python3
"""Run one command inside a tiny qemu guest that has SocketCAN and ``vcan0``.

Why: the host kernel of our dev/CI machines has no CAN support at all, so tests that need a
real ``socketcan`` bus boot Debian's stock kernel under qemu (software emulation, never KVM),
mount the host's root filesystem over 9p as the guest's root and run the command there. The
same absolute paths (repo, venv, /tmp) therefore work unchanged inside the guest.

The kernel (from ``apt-get download``, never installed), the few modules needed and a
busybox-static initramfs are prepared once and cached outside the repo in
``${EXO_VM_CACHE:-${XDG_CACHE_HOME:-~/.cache}/exo_ros/vm}``.

CLI::

    python3 test/vm/exo_vm.py prepare
    python3 test/vm/exo_vm.py run [--timeout S] [--cwd DIR] [-e K=V] -- CMD...

Stdlib only. The guest has no network device; only loopback exists inside.

Guest quirks: everything but /proc, /sys, /dev, /dev/shm and /run (guest-local) is the host's
filesystem over 9p (cache=loose): unix sockets and FIFOs cannot live there (qemu refuses
special files) - use /dev/shm; host-side changes made while the guest runs may be seen late.
"""

from __future__ import annotations

import argparse
import fcntl
import functools
import gzip
import hashlib
import io
import lzma
import os
import re
import secrets
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, NamedTuple

# Modules the guest loads (their dependencies are resolved from modules.dep).
GUEST_MODULES = ("virtio_pci", "9pnet_virtio", "9p", "can-raw", "vcan")
# Extra modules a caller may ask for (`prepare(extra)`, `run_in_vm(..., extra_modules=)`,
# `run --extra-module`): a veth pair between network namespaces and netem on it, for the
# two-host bench (bench/bench_two_hosts.py). Kept apart so that the suite's image stays as is.
NETEM_MODULES = ("veth", "sch_netem")
QEMU = "qemu-system-x86_64"
KERNEL_METAPACKAGE = "linux-image-amd64"
BASE_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
# 9p: a big msize speeds up reads; cache=loose makes Python imports far faster. The guest is
# short-lived and starts with an empty cache, so looseness only matters while it runs.
NINEP_OPTS = "trans=virtio,version=9p2000.L,msize=524288,cache=loose"
# quiet boot; panic (e.g. init died) reboots at once, which -no-reboot turns into qemu exiting;
# mitigations and crypto self-tests only cost boot time in a throwaway guest.
KERNEL_CMDLINE = " ".join(
    ("console=ttyS0", "quiet", "loglevel=3", "panic=-1", "mitigations=off",
     "random.trust_cpu=on", "cryptomgr.notests")
)  # fmt: skip
EXIT_GRACE_S = 10.0  # how long qemu may take to power off after the command's exit sentinel
NOT_STARTED = "exo_vm: the guest never started the command; its console:\n"
CACHE_LAYOUT = "2"  # bump when the cached kernel directory's contents change

# PID 1 of the guest. It never exits (that would panic the kernel); it powers off instead.
INIT_TEMPLATE = r"""#!/bin/busybox sh
/bin/busybox --install -s /bin
export PATH=/bin:/sbin:/usr/bin:/usr/sbin  # only /bin here; the rest is for chroot $R ip
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
dmesg -n 1
stty -onlcr 2>/dev/null
fail() { echo "EXO_VM_ERROR: $*"; sync; poweroff -f; sleep 5; echo o > /proc/sysrq-trigger; }
for m in @MODULES@; do insmod "/lib/modules/$m" || fail "insmod $m"; done
script=$(sed -n 's/.*exo\.script=\([^ ]*\).*/\1/p' /proc/cmdline)
R=/newroot
mount -t 9p -o @NINEP_OPTS@ hostroot $R || fail "cannot mount the host root over 9p"
mount -t proc proc $R/proc
mount -t sysfs sysfs $R/sys
mount -t devtmpfs devtmpfs $R/dev
mkdir -p $R/dev/shm $R/dev/pts
mount -t tmpfs -o mode=1777 tmpfs $R/dev/shm
mount -t devpts devpts $R/dev/pts
mount -t tmpfs -o mode=755 tmpfs $R/run
hostname exo-vm
ip link set lo up multicast on
ip route add 224.0.0.0/4 dev lo 2>/dev/null
chroot $R ip link add dev vcan0 type vcan || fail "cannot create vcan0"
chroot $R ip link set vcan0 up || fail "cannot bring vcan0 up"
chroot $R /bin/sh "$script" </dev/null
sync
poweroff -f
sleep 5
echo o > /proc/sysrq-trigger
"""


class VmResult(NamedTuple):
    """Outcome of one guest run.

    ``returncode`` is the command's exit code; 124 when ``timed_out``; 255 when the guest
    failed before reporting one (then ``output`` holds the whole console for diagnosis).
    """

    returncode: int
    output: str
    boot_seconds: float
    timed_out: bool


@dataclass(frozen=True)
class VmImage:
    """A prepared kernel + initramfs pair."""

    kernel: Path
    initrd: Path
    key: str


def cache_dir() -> Path:
    """Where kernels and initramfs images live (outside the repo, shared across clones)."""
    if os.environ.get("EXO_VM_CACHE"):
        return Path(os.environ["EXO_VM_CACHE"])
    xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(xdg) / "exo_ros" / "vm"


def _find_busybox() -> Path | None:
    """A statically linked busybox (a dynamic one cannot run inside the bare initramfs)."""
    for cand in ("/bin/busybox", "/usr/bin/busybox", shutil.which("busybox") or ""):
        if cand and Path(cand).is_file() and _is_static_elf(Path(cand)):
            return Path(cand)
    return None


def _is_static_elf(path: Path) -> bool:
    """True when the ELF64 file has no PT_INTERP program header (no dynamic loader)."""
    data = path.read_bytes()
    if data[:4] != b"\x7fELF" or data[4] != 2:
        return False
    phoff = int.from_bytes(data[32:40], "little")
    phentsize = int.from_bytes(data[54:56], "little")
    phnum = int.from_bytes(data[56:58], "little")
    for i in range(phnum):
        off = phoff + i * phentsize
        if int.from_bytes(data[off : off + 4], "little") == 3:  # PT_INTERP
            return False
    return True


def _run(cmd: list[str], cwd: Path | None = None) -> str:
    """Run a helper tool, returning stdout; raise with its stderr on failure."""
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()}")
    return proc.stdout


def _resolve_kernel_package() -> tuple[str, str]:
    """(package, version) of the kernel that ``linux-image-amd64`` currently points at.

    One ``apt-cache show`` of the metapackage: its Depends pins the exact kernel version.
    ``EXO_VM_KERNEL_PACKAGE`` picks another kernel package instead.
    """
    pkg = os.environ.get("EXO_VM_KERNEL_PACKAGE")
    show = _run(["apt-cache", "show", "--no-all-versions", pkg or KERNEL_METAPACKAGE])
    if pkg:
        match = re.search(r"^Version:\s*(\S+)", show, re.M)
        if match:
            return pkg, match.group(1)
    else:
        match = re.search(r"^Depends:.*?(linux-image-[0-9]\S*-amd64) \(= ([^)\s]+)\)", show, re.M)
        if match:
            return match.group(1), match.group(2)
    raise RuntimeError(f"apt-cache cannot resolve {pkg or KERNEL_METAPACKAGE}; run apt-get update")


def _module_load_order(moddir: Path, names: tuple[str, ...]) -> list[str]:
    """Relative paths of the wanted modules and their dependencies, dependencies first."""
    deps: dict[str, list[str]] = {}
    by_name: dict[str, str] = {}
    for line in (moddir / "modules.dep").read_text().splitlines():
        mod, _, rest = line.partition(":")
        deps[mod] = rest.split()
        by_name[re.sub(r"\.ko(\..*)?$", "", Path(mod).name).replace("-", "_")] = mod
    builtin_file = moddir / "modules.builtin"
    builtin = builtin_file.read_text() if builtin_file.exists() else ""
    order: list[str] = []

    def visit(mod: str) -> None:
        if mod in order:
            return
        for dep in deps.get(mod, []):
            visit(dep)
        order.append(mod)

    for name in names:
        mod = by_name.get(name.replace("-", "_"))
        if mod:
            visit(mod)
        elif f"/{name}.ko" not in builtin and f"/{name.replace('_', '-')}.ko" not in builtin:
            raise RuntimeError(f"kernel module {name} is neither a module nor built in")
    return order


def _read_module(path: Path) -> bytes:
    """Module bytes, decompressed so that busybox insmod needs no decompressor."""
    data = path.read_bytes()
    if path.suffix == ".xz":
        return lzma.decompress(data)
    if path.suffix == ".gz":
        return gzip.decompress(data)
    if path.suffix == ".zst":
        return subprocess.run(["zstd", "-dc", str(path)], capture_output=True, check=True).stdout
    return data


def _prepare_kernel(dest: Path, pkg: str, modules: tuple[str, ...] = GUEST_MODULES) -> None:
    """Download and unpack ``pkg``; keep the kernel (bzImage + PVH ELF) and ``modules``."""
    with tempfile.TemporaryDirectory(dir=dest.parent, prefix=".dl-") as tmp:
        work = Path(tmp)
        # As root, apt drops to user _apt, which cannot write to our private temp dir.
        sandbox = ["-o", "APT::Sandbox::User=root"] if os.geteuid() == 0 else []
        _run(["apt-get", "download", "-q", *sandbox, pkg], cwd=work)
        debs = list(work.glob("*.deb"))
        if len(debs) != 1:
            raise RuntimeError(f"apt-get download {pkg} produced {debs}")
        root = work / "root"
        _run(["dpkg-deb", "-x", str(debs[0]), str(root)])
        versions = [p.name for p in (root / "lib/modules").iterdir()]
        if len(versions) != 1:
            raise RuntimeError(f"unexpected module trees in {pkg}: {versions}")
        kver = versions[0]
        _run([_depmod(), "-b", str(root), kver])
        moddir = root / "lib/modules" / kver
        staging = work / "kernel"
        (staging / "modules").mkdir(parents=True)
        bzimage = root / "boot" / f"vmlinuz-{kver}"
        shutil.copy2(bzimage, staging / "vmlinuz")
        config = (root / "boot" / f"config-{kver}").read_text()
        vmlinux = _extract_vmlinux(bzimage) if "CONFIG_PVH=y" in config else None
        if vmlinux is not None:
            (staging / "vmlinux").write_bytes(vmlinux)
        names = []
        for rel in _module_load_order(moddir, modules):
            name = re.sub(r"\.ko(\..*)?$", ".ko", Path(rel).name)
            (staging / "modules" / name).write_bytes(_read_module(moddir / rel))
            names.append(name)
        (staging / "load_order").write_text("\n".join(names) + "\n")
        (staging / "kernel_release").write_text(kver + "\n")
        staging.rename(dest)


def _extract_vmlinux(bzimage: Path) -> bytes | None:
    """The uncompressed ELF kernel inside a bzImage, or None if its compression is unknown.

    Why: booting the ELF through its PVH entry skips the in-guest xz decompression, which
    takes about 3 s under TCG - half of the boot time.
    """
    data = bzimage.read_bytes()
    setup_sects = data[0x1F1] or 4
    offset = int.from_bytes(data[0x248:0x24C], "little")
    length = int.from_bytes(data[0x24C:0x250], "little")
    payload = data[(setup_sects + 1) * 512 + offset :][:length]
    try:
        if payload.startswith(b"\xfd7zXZ\x00"):
            elf = lzma.LZMADecompressor().decompress(payload)
        elif payload.startswith(b"\x1f\x8b"):
            elf = gzip.GzipFile(fileobj=io.BytesIO(payload)).read()
        else:
            return None
    except (lzma.LZMAError, OSError, EOFError):
        return None
    return elf if elf.startswith(b"\x7fELF") else None


def _depmod() -> str:
    """depmod lives in /sbin, which a non-root PATH often lacks."""
    return shutil.which("depmod") or next(
        (p for p in ("/sbin/depmod", "/usr/sbin/depmod") if Path(p).exists()), "depmod"
    )


def _cpio_newc(entries: list[tuple[str, int, bytes, int]]) -> bytes:
    """Build a newc cpio archive from (name, mode, data, rdev) without needing root or cpio."""
    out = bytearray()

    def pad() -> None:
        out.extend(b"\0" * (-len(out) % 4))

    for ino, (name, mode, data, rdev) in enumerate([*entries, ("TRAILER!!!", 0, b"", 0)], 1):
        fields = [ino, mode, 0, 0, 1, 0, len(data), 0, 0, rdev >> 8, rdev & 0xFF, len(name) + 1, 0]
        out.extend(b"070701" + "".join(f"{f:08x}" for f in fields).encode())
        out.extend(name.encode() + b"\0")
        pad()
        out.extend(data)
        pad()
    return bytes(out)


def _build_initramfs(kdir: Path, busybox: Path, dest: Path) -> None:
    """Write the gzip'd initramfs: busybox, /init, the modules and the mount points."""
    mods = (kdir / "load_order").read_text().split()
    init = INIT_TEMPLATE.replace("@MODULES@", " ".join(mods)).replace("@NINEP_OPTS@", NINEP_OPTS)
    dirs = ["bin", "dev", "proc", "sys", "newroot", "lib", "lib/modules"]
    entries: list[tuple[str, int, bytes, int]] = [(d, 0o40755, b"", 0) for d in dirs]
    entries.append(("dev/console", 0o20600, b"", (5 << 8) | 1))  # kernel opens it before init
    entries.append(("bin/busybox", 0o100755, busybox.read_bytes(), 0))
    entries.append(("init", 0o100755, init.encode(), 0))
    entries += [
        (f"lib/modules/{m}", 0o100644, (kdir / "modules" / m).read_bytes(), 0) for m in mods
    ]
    tmp = dest.with_suffix(f".tmp{os.getpid()}")
    tmp.write_bytes(gzip.compress(_cpio_newc(entries), compresslevel=6, mtime=0))
    tmp.rename(dest)


def _kernel_key(base: Path) -> tuple[str | None, str]:
    """(package or None, cache key) of the kernel to use.

    Asking apt-cache costs ~1 s, so the answer is remembered until apt's lists change.
    Offline (no apt answer) the newest cached kernel is used and the package is None.
    """
    lists = Path("/var/lib/apt/lists")
    stamp = f"{lists.stat().st_mtime_ns if lists.exists() else 0}:"
    stamp += os.environ.get("EXO_VM_KERNEL_PACKAGE", "")
    memo = base / "resolved"
    if memo.exists():
        old_stamp, _, rest = memo.read_text().strip().partition(" ")
        pkg, _, key = rest.partition(" ")
        if old_stamp == stamp and pkg and key:
            return pkg, key
    try:
        pkg, version = _resolve_kernel_package()
    except (RuntimeError, OSError):
        cached = sorted(
            base.glob(f"kernel{CACHE_LAYOUT}-*/vmlinuz"), key=lambda p: p.stat().st_mtime
        )
        if not cached:
            raise
        return None, cached[-1].parent.name.split("-", 1)[1]
    key = re.sub(r"[^A-Za-z0-9.+-]", "_", f"{pkg}_{version}")
    memo.write_text(f"{stamp} {pkg} {key}\n")
    return pkg, key


@functools.lru_cache(maxsize=2)
def prepare(extra: tuple[str, ...] = ()) -> VmImage:
    """Return the cached kernel + initramfs, building whatever is missing or outdated.

    Keyed by kernel package and version (a new Debian kernel triggers a rebuild) and by a hash
    of busybox + init logic for the initramfs. A lock file serialises concurrent preparers.
    ``extra`` modules (e.g. NETEM_MODULES) get a kernel directory of their own.
    """
    base = cache_dir()
    base.mkdir(parents=True, exist_ok=True)
    busybox = _find_busybox()
    if busybox is None:
        raise RuntimeError("no statically linked busybox; apt-get install busybox-static")
    with open(base / "prepare.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        pkg, key = _kernel_key(base)
        kdir = base / f"kernel{CACHE_LAYOUT}-{key}{''.join(f'+{m}' for m in extra)}"
        if not (kdir / "vmlinuz").exists():
            if pkg is None:
                raise RuntimeError(f"kernel {key} is not cached and apt cannot resolve one")
            _prepare_kernel(kdir, pkg, GUEST_MODULES + tuple(extra))
        digest = hashlib.sha256()
        for part in (INIT_TEMPLATE, NINEP_OPTS, (kdir / "load_order").read_text()):
            digest.update(part.encode())
        digest.update(busybox.read_bytes())
        initrd = kdir / f"initramfs-{digest.hexdigest()[:16]}.cpio.gz"
        if not initrd.exists():
            _build_initramfs(kdir, busybox, initrd)
        kernel = kdir / "vmlinux" if (kdir / "vmlinux").exists() else kdir / "vmlinuz"
        return VmImage(kernel=kernel, initrd=initrd, key=key)


def _has_network() -> bool:
    """Whether this network namespace has any interface but lo (/proc, unlike /sys, is per-ns)."""
    lines = Path("/proc/self/net/dev").read_text().splitlines()[2:]
    return any(line.split(":", 1)[0].strip() != "lo" for line in lines)


def vm_available() -> tuple[bool, str]:
    """Whether qemu, busybox and a kernel can be had here, with the reason when not."""
    if sys.platform != "linux" or os.uname().machine != "x86_64":
        return False, f"the test VM needs an x86_64 Linux host, not {os.uname().machine}"
    if shutil.which(QEMU) is None:
        return False, f"{QEMU} not found (run scripts/vm-deps.sh)"
    if _find_busybox() is None:
        return False, "no static busybox (run scripts/vm-deps.sh)"
    if any(cache_dir().glob(f"kernel{CACHE_LAYOUT}-*/vmlinuz")):
        return True, "kernel cached"
    for tool in ("apt-get", "apt-cache", "dpkg-deb"):
        if shutil.which(tool) is None:
            return False, f"{tool} not found: cannot fetch a Debian kernel"
    if not Path(_depmod()).exists() and shutil.which("depmod") is None:
        return False, "depmod not found (run scripts/vm-deps.sh)"
    try:
        _resolve_kernel_package()
    except (RuntimeError, OSError) as exc:
        return False, str(exc)
    if not _has_network():
        return False, (
            "no kernel cached and no network here (only lo, e.g. inside the test network "
            "namespace): run scripts/vm-deps.sh or `python3 test/vm/exo_vm.py prepare` first"
        )
    return True, "kernel downloadable"


def venv_env(**extra: str) -> dict[str, str]:
    """Environment for a guest command that should use this process's Python/venv.

    PATH starts with the directory of ``sys.executable`` (the venv's bin works unchanged in
    the guest: same paths); PYTHONUNBUFFERED keeps output ordered on the serial console.
    """
    env = {"PATH": f"{Path(sys.executable).parent}:{BASE_PATH}", "PYTHONUNBUFFERED": "1"}
    if sys.prefix != sys.base_prefix:
        env["VIRTUAL_ENV"] = sys.prefix
    if os.environ.get("EXO_ROS_POSE_DIR"):  # the suite keeps pose files out of the source
        env["EXO_ROS_POSE_DIR"] = os.environ["EXO_ROS_POSE_DIR"]
    env.update(extra)
    return env


def _run_script(command: str, env: dict[str, str] | None, cwd: str, nonce: str) -> str:
    """The guest-side script: clean environment, cwd, sentinels around the command."""
    # PYTHONDONTWRITEBYTECODE: the guest's root is the host's tree over 9p, and a .pyc the
    # guest rewrote was read torn by a host process beside it ("marshal data too short": a
    # node died before its first line while the VM layer ran beside the process layer).
    full_env = {"PATH": BASE_PATH, "HOME": "/root", "LANG": "C.UTF-8", "TERM": "dumb",
                "PYTHONDONTWRITEBYTECODE": "1"}
    full_env.update(env or {})
    assigns = " ".join(shlex.quote(f"{k}={v}") for k, v in full_env.items())
    return (
        f"printf 'EXO_VM_START_{nonce}\\n'\n"
        f"cd {shlex.quote(cwd)} && env -i {assigns} /bin/sh -c {shlex.quote(command)} </dev/null\n"
        "rc=$?\n"
        "sync\n"
        f"printf '\\nEXO_VM_EXIT_{nonce}=%d\\n' \"$rc\"\n"
    )


def _qemu_argv(image: VmImage, script: Path, memory_mb: int, cpus: int) -> list[str]:
    """qemu command line: TCG only (KVM is unusable here), no NIC, host root over 9p."""
    return [
        QEMU, "-nodefaults", "-no-user-config", "-no-reboot",
        "-machine", "pc", "-accel", "tcg,thread=multi", "-cpu", "max",
        "-m", str(memory_mb), "-smp", str(cpus),
        "-display", "none", "-vga", "none", "-monitor", "none", "-serial", "stdio",
        "-nic", "none",
        "-virtfs", "local,path=/,mount_tag=hostroot,security_model=passthrough,multidevs=remap",
        "-kernel", str(image.kernel), "-initrd", str(image.initrd),
        "-append", f"{KERNEL_CMDLINE} exo.script={script}",
    ]  # fmt: skip


def run_in_vm(
    command: str,
    timeout_s: float,
    env: dict[str, str] | None = None,
    cwd: str | None = None,
    memory_mb: int = 2048,
    cpus: int = 2,
    echo: IO[str] | None = None,
    extra_modules: tuple[str, ...] = (),
) -> VmResult:
    """Boot the guest, run ``command`` via ``/bin/sh -c`` in ``cwd`` and power off.

    ``env`` is added to a minimal base environment (PATH, HOME, LANG, TERM) - the host's
    environment is NOT inherited. ``cwd`` defaults to the caller's cwd (same paths inside).
    ``timeout_s`` covers boot + command; on expiry qemu is killed. ``echo``, if given,
    receives the command's output live (the CLI uses it). ``extra_modules`` are loaded too.
    """
    image = prepare(tuple(extra_modules))
    nonce = secrets.token_hex(6)
    start_mark = f"EXO_VM_START_{nonce}\n".encode()
    exit_re = re.compile(rb"\nEXO_VM_EXIT_" + nonce.encode() + rb"=(\d+)\n")
    runs = cache_dir() / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=runs) as tmp:
        script = Path(tmp) / "run.sh"
        script.write_text(_run_script(command, env, cwd or os.getcwd(), nonce))
        t0 = time.monotonic()
        proc = subprocess.Popen(
            _qemu_argv(image, script, memory_mb, cpus),
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        )  # fmt: skip
        console = bytearray()
        state: dict[str, float | int | None] = {"boot": None, "exit": None}
        reader = threading.Thread(
            target=_read_console, args=(proc, console, start_mark, exit_re, state, echo, t0)
        )
        reader.start()
        try:
            timed_out = _wait(proc, state, t0 + timeout_s)
        finally:  # never leave a qemu behind, even on KeyboardInterrupt
            if proc.poll() is None:
                proc.kill()
            proc.wait()
            reader.join(timeout=5)
    return _result(bytes(console), start_mark, exit_re, state, timed_out, time.monotonic() - t0)


def _wait(
    proc: subprocess.Popen[bytes], state: dict[str, float | int | None], deadline: float
) -> bool:
    """Wait for qemu to exit; True if the deadline passed before the command finished."""
    exit_seen_at: float | None = None
    while proc.poll() is None:
        now = time.monotonic()
        if state["exit"] is not None:
            exit_seen_at = exit_seen_at or now
            if now > exit_seen_at + EXIT_GRACE_S:
                return False  # the command is done; don't wait for a slow poweroff
        elif now > deadline:
            return True
        time.sleep(0.05)
    return False


def _read_console(
    proc: subprocess.Popen[bytes],
    console: bytearray,
    start_mark: bytes,
    exit_re: re.Pattern[bytes],
    state: dict[str, float | int | None],
    echo: IO[str] | None,
    t0: float,
) -> None:
    """Collect the serial console; note boot time and exit code; echo the command's lines."""
    assert proc.stdout is not None
    held_blank = False  # a lone blank line may be the newline printed before the exit mark
    for line in iter(proc.stdout.readline, b""):
        console.extend(line)
        if state["boot"] is None:
            if console.endswith(start_mark):
                state["boot"] = time.monotonic() - t0
            continue
        match = exit_re.search(console[-len(line) - 1 :])
        if match:
            state["exit"] = int(match.group(1))
            continue
        if echo is not None and state["exit"] is None:
            if held_blank:
                echo.write("\n")
            held_blank = line == b"\n"
            if not held_blank:
                echo.write(line.decode(errors="replace"))
            echo.flush()


def _result(
    console: bytes,
    start_mark: bytes,
    exit_re: re.Pattern[bytes],
    state: dict[str, float | int | None],
    timed_out: bool,
    wall: float,
) -> VmResult:
    """Cut the command's own output out of the console and pair it with its exit code."""
    begin = console.find(start_mark)
    boot = float(state["boot"]) if state["boot"] is not None else wall
    if begin < 0:
        text = NOT_STARTED + console.decode(errors="replace")
        return VmResult(124 if timed_out else 255, text, boot, timed_out)
    body = console[begin + len(start_mark) :]
    match = exit_re.search(b"\n" + body)
    if match:
        out = body[: max(match.start() - 1, 0)]  # drop the newline printed before the mark
        return VmResult(int(match.group(1)), out.decode(errors="replace"), boot, False)
    return VmResult(124 if timed_out else 255, body.decode(errors="replace"), boot, timed_out)


def main(argv: list[str] | None = None) -> int:
    """CLI entry point: ``prepare`` or ``run [--timeout S] -- CMD...``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="action", required=True)
    prep = sub.add_parser("prepare", help="download the kernel and build the initramfs (cached)")
    sub.add_parser("check", help="print whether the VM can run here")
    run = sub.add_parser("run", help="run CMD in the guest; exit with its exit code")
    run.add_argument("--timeout", type=float, default=600.0, help="seconds for boot + command")
    run.add_argument("--cwd", default=None, help="working directory (default: current)")
    run.add_argument("-e", "--env", action="append", default=[], metavar="K=V")
    run.add_argument("--memory-mb", type=int, default=2048)
    run.add_argument("--cpus", type=int, default=2)
    for p in (prep, run):
        p.add_argument("--extra-module", action="append", default=[], metavar="NAME",
                       help=f"also load this kernel module (e.g. {' '.join(NETEM_MODULES)})")
    run.add_argument("cmd", nargs=argparse.REMAINDER)
    args = parser.parse_args(argv)
    if args.action == "check":
        ok, reason = vm_available()
        print(f"{'available' if ok else 'unavailable'}: {reason}")
        return 0 if ok else 1
    if args.action == "prepare":
        t0 = time.monotonic()
        image = prepare(tuple(args.extra_module))
        print(f"kernel {image.kernel}\ninitrd {image.initrd}\n({time.monotonic() - t0:.1f} s)")
        return 0
    cmd = args.cmd[1:] if args.cmd[:1] == ["--"] else args.cmd
    if not cmd:
        parser.error("run needs a command after --")
    env = dict(kv.split("=", 1) for kv in args.env)
    command = cmd[0] if len(cmd) == 1 else shlex.join(cmd)
    res = run_in_vm(command, args.timeout, env=env, cwd=args.cwd, memory_mb=args.memory_mb,
                    cpus=args.cpus, echo=sys.stdout,
                    extra_modules=tuple(args.extra_module))  # fmt: skip
    if res.output.startswith(NOT_STARTED):
        sys.stdout.write(res.output)
    status = "timed out" if res.timed_out else f"exit {res.returncode}"
    print(f"[exo_vm] {status}, boot {res.boot_seconds:.1f} s", file=sys.stderr)
    return res.returncode


if __name__ == "__main__":
    sys.exit(main())
