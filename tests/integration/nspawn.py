"""A minimal Debian booted under its own systemd: the flight install as the README deploys it.

Used by ``test_systemd_boot.py`` (``make systemd-test``). Three steps:

1. ``base_root``: ``debootstrap --variant=minbase`` a Debian root with systemd,
   dbus and Python (Debian's own packages). It is built once into a cache
   directory and reused, keyed by the suite, the variant, the package list
   and the architecture (``cache_dir()``: ``$COMPANION_SYSTEMD_CACHE``, else
   ``.cache/systemd-boot`` in the checkout). A root older than ``MAX_AGE_DAYS``
   is built again; delete the directory to force it.
2. ``install``: a fresh copy of that root per run, the checkout's files copied
   into it, then the README's own "Install" block, extracted from README.md,
   run in it with ``chroot`` (so the README and what is tested cannot drift
   apart), and the units enabled. Nothing is mounted for it. The project and
   its dependencies are installed from the checkout and the package index on
   every run, as on a companion computer.
3. ``Container``: ``systemd-nspawn -b --private-network --register=no
   --keep-unit`` boots it (systemd as its PID 1, loopback only); commands run
   in it with ``nsenter -t <its init> -a``; ``close()`` powers it off (SIGTERM
   to nspawn: SIGRTMIN+3 to its init), kills what is left if that does not
   finish in time, and checks that no process of its PID namespace and no
   mount under the run directory is left. A test process killed outright
   still powers it off: nspawn gets SIGTERM when its parent dies.

Needs root, ``debootstrap``, ``systemd-nspawn`` (package systemd-container),
``nsenter`` and ``chroot``; ``unavailable()`` says which is missing.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from companion import processes

REPO = Path(__file__).resolve().parents[2]
SUITE = "bookworm"  # Debian 12: Python 3.11, systemd 252, as on Raspberry Pi OS
VARIANT = "minbase"
PACKAGES = ("systemd", "systemd-sysv", "dbus", "python3", "python3-venv", "iproute2", "ca-certificates")
RECIPE = 1  # bump when base_root's steps change: a new cache key
MAX_AGE_DAYS = 30
CHECKOUT_IN_ROOT = "/usr/local/src/encircle-companion"  # where the README's /path/to/this/checkout is
README_CHECKOUT = "/path/to/this/checkout"
HOST_CA_BUNDLE = Path("/etc/ssl/certs/ca-certificates.crt")
CONTAINER_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
TOOLS = ("debootstrap", "systemd-nspawn", "nsenter", "chroot", "umount")


class NspawnError(RuntimeError):
    pass


def unavailable() -> str | None:
    """Why the container cannot be built here (None: it can)."""
    if not sys.platform.startswith("linux"):
        return "Linux only"
    if os.geteuid() != 0:
        return "needs root (debootstrap, chroot, systemd-nspawn)"
    missing = [t for t in TOOLS if shutil.which(t) is None]
    if missing:
        return f"{', '.join(missing)} not installed (apt-get install debootstrap systemd-container)"
    return None


def cache_dir() -> Path:
    return Path(os.environ.get("COMPANION_SYSTEMD_CACHE") or REPO / ".cache" / "systemd-boot")


def _log_tail(path: Path, n: int = 4000) -> str:
    try:
        return path.read_text(errors="replace")[-n:]
    except OSError:
        return ""


def _run_logged(cmd: list[str], log: Path, timeout_s: float, env: dict[str, str] | None = None,
                cwd: Path | None = None) -> None:
    with open(log, "ab") as f:
        f.write(f"$ {' '.join(cmd)}\n".encode())
        f.flush()
        try:
            r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                               timeout=timeout_s, env=env, cwd=cwd)
        except subprocess.TimeoutExpired:
            raise NspawnError(f"{cmd[0]} did not finish within {timeout_s:g} s; log {log}:\n{_log_tail(log)}") from None
    if r.returncode != 0:
        raise NspawnError(f"{' '.join(cmd[:3])}... exited {r.returncode}; log {log}:\n{_log_tail(log)}")


# -- 1. the Debian root, cached ------------------------------------------------------------


def _arch() -> str:
    return subprocess.run(["dpkg", "--print-architecture"], capture_output=True, text=True, check=True).stdout.strip()


def base_key() -> str:
    spec = {"suite": SUITE, "variant": VARIANT, "include": sorted(PACKAGES), "arch": _arch(), "recipe": RECIPE}
    return f"{SUITE}-{VARIANT}-{hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:12]}"


def base_root(log: Path) -> tuple[Path, bool]:
    """The cached Debian root (built now if missing or older than MAX_AGE_DAYS); and whether it was reused."""
    cache = cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    root = cache / base_key()
    stamp = root / ".companion-test-complete"
    if stamp.exists() and time.time() - stamp.stat().st_mtime < MAX_AGE_DAYS * 86400:
        return root, True
    build = cache / f".build-{root.name}-{os.getpid()}"
    shutil.rmtree(build, ignore_errors=True)
    cmd = ["debootstrap", f"--variant={VARIANT}", f"--include={','.join(PACKAGES)}", SUITE, str(build)]
    try:
        _run_logged(cmd, log, timeout_s=1800)
        (build / stamp.name).write_text(" ".join(cmd) + "\n")
        if stamp.exists() and time.time() - stamp.stat().st_mtime < MAX_AGE_DAYS * 86400:
            return root, False  # another run built it meanwhile: keep that one (it may be copying it)
        old = cache / f".old-{root.name}-{os.getpid()}"
        if root.exists():
            root.rename(old)
        build.rename(root)  # atomic: a root is either complete or absent
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(build, ignore_errors=True)
    return root, False


# -- 2. the flight install, as the README says -----------------------------------------------


def checkout_files(repo: Path = REPO) -> list[str]:
    """The checkout's files as git sees them (tracked, and new ones not ignored); all but the usual
    build/venv/cache directories where this is no git work tree."""
    r = subprocess.run(["git", "-C", str(repo), "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                       capture_output=True)
    if r.returncode == 0:
        return [f for f in r.stdout.decode().split("\0") if f and (repo / f).is_file()]
    skip = {".git", ".venv", "out", ".cache", "build", "__pycache__", ".pytest_cache", ".hypothesis"}
    out = []
    for dirpath, dirnames, filenames in os.walk(repo):
        dirnames[:] = [d for d in dirnames if d not in skip and not d.endswith(".egg-info")]
        out += [os.path.relpath(os.path.join(dirpath, f), repo) for f in filenames]
    return out


def readme_install_block(readme: Path = REPO / "README.md") -> str:
    """The shell block under **Install** in "Deploying on a companion computer"."""
    text = readme.read_text()
    m = re.search(r"^\*\*Install\*\*.*?\n```sh\n(.*?)\n```", text, re.S | re.M)
    if m is None:
        raise NspawnError("README.md has no ```sh block after **Install**")
    block = m.group(1)
    for needed in (README_CHECKOUT, "python3 -m venv /opt/companion/venv", "/etc/systemd/system/", "systemd-sysusers"):
        if needed not in block:
            raise NspawnError(f"README's Install block no longer has {needed!r}: update tests/integration/nspawn.py")
    return block


def _mounts_under(path: Path) -> list[str]:
    prefix = str(path.resolve())
    out = []
    with open("/proc/self/mountinfo") as f:
        for line in f:
            mp = line.split()[4].replace("\\040", " ")
            if mp == prefix or mp.startswith(prefix + "/"):
                out.append(mp)
    return out


def umount_all_under(path: Path) -> list[str]:
    """Unmount (lazily, deepest first) whatever is mounted under ``path``; what was there."""
    left = _mounts_under(path)
    for mp in sorted(left, key=len, reverse=True):
        subprocess.run(["umount", "-l", mp], capture_output=True, timeout=30)
    return left


def install(base: Path, root: Path, log: Path, units: tuple[str, ...]) -> dict[str, float]:
    """A fresh copy of ``base`` at ``root`` with the checkout installed by the README's steps; timings."""
    t: dict[str, float] = {}
    t0 = time.monotonic()
    _run_logged(["cp", "-a", "--reflink=auto", str(base), str(root)], log, timeout_s=600)
    t["copy the cached root"] = time.monotonic() - t0
    src = root / CHECKOUT_IN_ROOT.lstrip("/")
    for f in checkout_files():
        (src / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / f, src / f)
    # The network as the host sees it: its resolver, and its CA bundle (pip is told to use
    # it: a host behind a TLS-inspecting proxy needs the proxy's CA; elsewhere it is Debian's).
    resolv = root / "etc" / "resolv.conf"
    if resolv.is_symlink() or resolv.exists():
        resolv.unlink()
    shutil.copyfile("/etc/resolv.conf", resolv)
    if HOST_CA_BUNDLE.exists():
        shutil.copyfile(HOST_CA_BUNDLE, root / HOST_CA_BUNDLE.relative_to("/"))
    env = {
        "PATH": CONTAINER_PATH, "HOME": "/root", "LANG": "C.UTF-8", "TERM": "dumb",
        # This sandbox hides /proc/1/root, so systemctl cannot tell it runs in a chroot and
        # `systemctl daemon-reload` would fail ("not booted with systemd"); on a machine where
        # it can, it prints "Running in chroot, ignoring command" either way.
        "SYSTEMD_OFFLINE": "1",
        "PIP_CERT": str(HOST_CA_BUNDLE),
        "PIP_DISABLE_PIP_VERSION_CHECK": "1", "PIP_PROGRESS_BAR": "off", "PIP_DEFAULT_TIMEOUT": "120",
    }
    block = readme_install_block().replace(README_CHECKOUT, CHECKOUT_IN_ROOT)
    t0 = time.monotonic()
    _run_logged(["chroot", str(root), "/bin/sh", "-exc", f"cd {CHECKOUT_IN_ROOT}\n{block}\n"],
                log, timeout_s=1200, env=env)
    t["README install block (pip included)"] = time.monotonic() - t0
    _run_logged(["chroot", str(root), "systemctl", "enable", *units], log, timeout_s=60, env=env)
    _run_logged(["chroot", str(root), "/opt/companion/venv/bin/pip", "list", "--format=freeze"], log, timeout_s=120, env=env)
    return t


# -- 3. booting it ------------------------------------------------------------------------


def _status(pid: int) -> dict[str, str]:
    out = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                k, _, v = line.partition(":")
                out[k] = v.strip()
    except OSError:
        pass
    return out


def _pids() -> list[int]:
    return [int(d) for d in os.listdir("/proc") if d.isdigit()]


def _alive(pid: int) -> bool:
    st = _status(pid)
    return bool(st) and not st.get("State", "").startswith("Z")


def _wait_gone(pid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not _alive(pid):
            return True
        time.sleep(0.1)
    return not _alive(pid)


class Container:
    """One booted root: ``systemd-nspawn -b --private-network --register=no --keep-unit``."""

    def __init__(self, root: Path, logdir: Path, machine: str) -> None:
        self.root, self.logdir, self.machine = root, logdir, machine
        self.console = logdir / "console.log"
        self.popen: subprocess.Popen | None = None
        self.init_pid: int | None = None
        self.pid_ns: str | None = None
        self.booted_at = 0.0  # time.monotonic() when nspawn was started
        self.config: dict = {}  # the installed /etc/companion/companion.yaml (the test fills it in)

    def boot(self, timeout_s: float = 60.0) -> None:
        cmd = ["systemd-nspawn", "-D", str(self.root), "-b", "--private-network", "--register=no", "--keep-unit",
               f"--machine={self.machine}", "--console=read-only"]
        with open(self.console, "wb") as f:
            self.popen = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                          start_new_session=True, preexec_fn=processes.die_with_parent)  # SIGTERM powers it off
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.popen.poll() is not None:
                raise NspawnError(f"systemd-nspawn exited {self.popen.returncode}:\n{_log_tail(self.console)}")
            for pid in _pids():
                st = _status(pid)
                if st.get("PPid") == str(self.popen.pid) and st.get("NSpid", "").split()[-1:] == ["1"]:
                    self.init_pid = pid
                    self.pid_ns = os.readlink(f"/proc/{pid}/ns/pid")
                    return
            time.sleep(0.1)
        raise NspawnError(f"no init process in the container after {timeout_s:g} s:\n{_log_tail(self.console)}")

    # -- inside it --

    def run(self, *cmd: str, timeout_s: float = 60.0, check: bool = True) -> subprocess.CompletedProcess:
        """``cmd`` inside the container (all its namespaces, its root, its PATH)."""
        env = {"PATH": CONTAINER_PATH, "LANG": "C.UTF-8", "TERM": "dumb", "SYSTEMD_PAGER": "", "SYSTEMD_COLORS": "0"}
        r = subprocess.run(["nsenter", "-t", str(self.init_pid), "-a", *cmd], capture_output=True, timeout=timeout_s,
                           env=env, stdin=subprocess.DEVNULL)
        r = subprocess.CompletedProcess(r.args, r.returncode, r.stdout.decode(errors="replace"), r.stderr.decode(errors="replace"))
        if check and r.returncode != 0:
            raise NspawnError(f"in the container: {' '.join(cmd)} exited {r.returncode}:\n{r.stdout[-2000:]}{r.stderr[-2000:]}")
        return r

    def show(self, unit: str, *props: str) -> dict[str, str]:
        """``systemctl show -p ...``; {} while systemd does not answer yet."""
        try:
            r = self.run("systemctl", "show", unit, *(f"--property={p}" for p in props), timeout_s=20, check=False)
        except subprocess.TimeoutExpired:
            return {}
        if r.returncode != 0:
            return {}
        return dict(line.split("=", 1) for line in r.stdout.splitlines() if "=" in line)

    def cursor(self) -> str:
        r = self.run("journalctl", "--no-pager", "-n", "0", "--show-cursor")
        m = re.search(r"^-- cursor: (.+)$", r.stdout, re.M)
        if m is None:
            raise NspawnError(f"journalctl printed no cursor: {r.stdout!r}")
        return m.group(1)

    def journal(self, unit: str, after: str | None = None, fmt: str = "short") -> str:
        args = ["journalctl", "--no-pager", "-o", fmt, "-u", unit]
        if after:
            args.append(f"--after-cursor={after}")
        return self.run(*args, timeout_s=60).stdout

    def listener(self, seconds: float, port: int = 14550, until_modes: tuple[str, ...] = ()) -> subprocess.Popen:
        """``tests/integration/gcs_listen.py`` in the container's network namespace (this checkout's
        Python and code: nothing of the test is installed in the container); returns once it listens."""
        env = dict(os.environ, PYTHONPATH=str(REPO))
        p = subprocess.Popen(["nsenter", f"--net=/proc/{self.init_pid}/ns/net", sys.executable, "-m",
                              "tests.integration.gcs_listen", "--port", str(port), "--seconds", str(seconds),
                              "--until-modes", ",".join(until_modes)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, cwd=REPO, env=env,
                             bufsize=0)  # unbuffered: reading the "listening" line takes nothing more
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            ready, _, _ = select.select([p.stderr], [], [], 0.5)
            if ready:
                line = p.stderr.readline()
                if line.strip() == b"listening":
                    return p
            if p.poll() is not None:
                raise NspawnError(f"gcs_listen exited {p.returncode}: {p.stderr.read().decode(errors='replace')}")
        p.kill()
        p.wait()
        raise NspawnError("gcs_listen did not start listening within 30 s")

    @staticmethod
    def heard(p: subprocess.Popen, timeout_s: float) -> dict:
        """What a listener heard: when it ends by itself, or when stopped (SIGTERM) after ``timeout_s``."""
        try:
            out, err = p.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGTERM)
            try:
                out, err = p.communicate(timeout=10.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()
                raise NspawnError("gcs_listen did not stop within 10 s of SIGTERM") from None
        if p.returncode != 0:
            raise NspawnError(f"gcs_listen exited {p.returncode}: {err.decode(errors='replace')}")
        return json.loads(out)

    def listen(self, seconds: float) -> dict:
        return self.heard(self.listener(seconds), seconds + 30.0)

    # -- tearing it down --

    def leftovers(self) -> list[int]:
        """Processes still in the container's PID namespace."""
        if self.pid_ns is None:
            return []
        out = []
        for pid in _pids():
            try:
                if os.readlink(f"/proc/{pid}/ns/pid") == self.pid_ns and _alive(pid):
                    out.append(pid)
            except OSError:
                pass
        return out

    def save_journal(self) -> None:
        if self.popen is None or self.popen.poll() is not None or self.init_pid is None:
            return
        try:
            r = self.run("journalctl", "--no-pager", "-o", "short-monotonic", "-b", timeout_s=60, check=False)
            (self.logdir / "journal.txt").write_text(r.stdout + r.stderr)
        except (subprocess.TimeoutExpired, OSError):
            pass

    def close(self, timeout_s: float = 60.0) -> list[str]:
        """Power the container off (kill it if that takes longer than ``timeout_s``); problems found."""
        problems = []
        self.save_journal()
        if self.popen is not None and self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)  # nspawn -b: SIGRTMIN+3 to the container's init (poweroff)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                problems.append(f"the container did not power off within {timeout_s:g} s: killed")
                if self.init_pid is not None and _alive(self.init_pid):
                    os.kill(self.init_pid, signal.SIGKILL)  # PID 1 of its namespace: every process in it goes too
                    _wait_gone(self.init_pid, 20.0)
                if self.popen.poll() is None:
                    self.popen.kill()
                self.popen.wait(timeout=30)
        left = self.leftovers()
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        if left:
            problems.append(f"processes of the container left after it stopped: {left}")
        mounts = umount_all_under(self.root)
        if mounts:
            problems.append(f"mounts left under {self.root}: {mounts}")
        return problems
