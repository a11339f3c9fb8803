"""Start and stop the real flight stacks (PX4 SITL with SIH, ArduCopter SITL) for tests and benches.

The stacks are test peers, like MAVSDK: not part of the product.  Their prebuilt copies live in
``../shared/real-sitl/`` beside this repository (``px4-sih/``, ``arducopter/``); set
``VTOL_REAL_SITL_DIR`` to a folder of the same layout to use your own builds:

    px4-sih/bin/px4   px4-sih/etc/        (PX4 ``build/px4_sitl_default/{bin,etc}``)
    arducopter/arducopter  arducopter/copter.parm   (``build/sitl/bin/arducopter`` and
                                                      ``Tools/autotest/default_params/copter.parm``)

Each start gets its own instance number (ports), its own temporary folder (fresh parameters,
logs) and its own process group, so a stop (SIGTERM to the group, SIGKILL after a grace) leaves
nothing behind.

PX4: the module commands (``px4-param``, ``px4-commander``, ...) must be symlinks to ``px4``.  A
copy made without symlinks holds them as three-byte text files ("px4"); ``start`` then builds a
shadow ``bin/`` of proper symlinks in the instance folder, so either layout works.

    with RealStack.start("px4", instance=0) as st:       # or "arducopter"
        st.url            # what the daemon connects to: udpin:127.0.0.1:14540 / tcp:127.0.0.1:5760
        st.sysid          # the autopilot's MAVLink system id (PX4: instance + 1)

No wall-clock logic beyond start-up and shutdown waits; the stacks themselves run in real time.
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ENV_DIR = "VTOL_REAL_SITL_DIR"
ENV_SPEEDUP = "VTOL_ARDUCOPTER_SPEEDUP"
KINDS = ("px4", "arducopter")
ROOT = Path(__file__).resolve().parent.parent
DEFAULT_HOME = (47.397742, 8.545594, 488.0)   # both stacks' default (Zurich)

READY = {"px4": re.compile(r"Ready for takeoff"), "arducopter": re.compile(r"Waiting for connection")}


class RealStackUnavailable(RuntimeError):
    """The stack is not installed where we look; the message says where and how to point at one."""


def real_sitl_dir() -> Path:
    """``$VTOL_REAL_SITL_DIR``, else ``<repo>/../shared/real-sitl``."""
    env = os.environ.get(ENV_DIR)
    return Path(env).expanduser().resolve() if env else (ROOT.parent / "shared" / "real-sitl").resolve()


def _files(kind: str, base: Path) -> list[Path]:
    if kind == "px4":
        return [base / "px4-sih" / "bin" / "px4", base / "px4-sih" / "etc" / "init.d-posix" / "rcS"]
    if kind == "arducopter":
        return [base / "arducopter" / "arducopter", base / "arducopter" / "copter.parm"]
    raise ValueError(f"unknown real stack {kind!r}; choose one of {KINDS}")


def unavailable_reason(kind: str) -> str:
    """'' when ``kind`` can be started here, else why not (for pytest's skip reason)."""
    base = real_sitl_dir()
    missing = [str(p) for p in _files(kind, base) if not p.exists()]
    if missing:
        return (f"{kind} SITL not found ({', '.join(missing)} missing); set {ENV_DIR} to a folder "
                f"with px4-sih/ and arducopter/ (see bench/real_stacks.py)")
    return ""


def _px4_shadow_bin(src_bin: Path, dst_bin: Path) -> None:
    dst_bin.mkdir(parents=True, exist_ok=True)
    (dst_bin / "px4").symlink_to(src_bin / "px4")
    for f in src_bin.iterdir():
        if f.name == "px4":
            continue
        target = f
        if f.is_file() and not f.is_symlink() and f.stat().st_size <= 8:
            try:
                if f.read_text().strip() == "px4":
                    target = Path("px4")   # a module link stored as text: make it a real link
            except (OSError, UnicodeDecodeError):
                pass
        (dst_bin / f.name).symlink_to(target)


def arducopter_speedup() -> float:
    """ArduCopter SITL's ``--speedup`` (its simulation clock over the wall clock), from
    ``VTOL_ARDUCOPTER_SPEEDUP``; 1 (real time) unless set."""
    raw = os.environ.get(ENV_SPEEDUP, "1")
    try:
        x = float(raw)
    except ValueError:
        raise ValueError(f"{ENV_SPEEDUP}={raw!r} is not a number (ArduCopter SITL's --speedup, e.g. 1 or 2)") from None
    if not 0.1 <= x <= 20.0:
        raise ValueError(f"{ENV_SPEEDUP}={raw!r} is outside 0.1-20 (ArduCopter SITL's --speedup)")
    return x


@dataclass
class RealStack:
    """One running stack; see the module docstring."""

    kind: str
    instance: int
    proc: subprocess.Popen
    folder: Path
    url: str
    sysid: int
    log_path: Path
    _keep: bool = False
    _reader: threading.Thread | None = field(default=None, repr=False)

    @classmethod
    def start(cls, kind: str, instance: int = 0, *, home=DEFAULT_HOME, folder: str | None = None,
              ready_timeout_s: float = 60.0, extra_args=()) -> "RealStack":
        """Start ``kind`` ("px4" | "arducopter") as ``instance`` and wait for its ready line."""
        why = unavailable_reason(kind)
        if why:
            raise RealStackUnavailable(why)
        base = real_sitl_dir()
        keep = folder is not None
        work = Path(folder) if folder else Path(tempfile.mkdtemp(prefix=f"real-{kind}-{instance}-"))
        work.mkdir(parents=True, exist_ok=True)
        log_path = work / "stack.log"
        env = dict(os.environ)
        for stale in ("bin", "rootfs"):   # a reused folder starts fresh too (parameters, dataman)
            shutil.rmtree(work / stale, ignore_errors=True)
        if kind == "px4":
            src = base / "px4-sih"
            root = work / "rootfs"
            root.mkdir()
            _px4_shadow_bin(src / "bin", work / "bin")
            (root / "etc").symlink_to(src / "etc")
            env.update(PX4_SYS_AUTOSTART="10040", PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim",
                       PX4_HOME_LAT=str(home[0]), PX4_HOME_LON=str(home[1]), PX4_HOME_ALT=str(home[2]))
            cmd = [str(work / "bin" / "px4"), "-d", "-i", str(instance), *extra_args]
            cwd, url, sysid = root, f"udpin:127.0.0.1:{14540 + instance}", instance + 1
        else:
            src = base / "arducopter"
            cmd = [str(src / "arducopter"), "--model", "+", "--speedup", f"{arducopter_speedup():g}", "--defaults",
                   str(src / "copter.parm"), "-w", "-I", str(instance),
                   "--home", f"{home[0]},{home[1]},{home[2]},0", *extra_args]
            cwd, url, sysid = work, f"tcp:127.0.0.1:{5760 + 10 * instance}", 1
        log = open(log_path, "wb")
        proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        st = cls(kind, instance, proc, work, url, sysid, log_path, keep)
        ready = threading.Event()
        pattern = READY[kind]

        def pump():
            # copy the stack's output to its log (and watch for the ready line) until it exits
            for line in iter(proc.stdout.readline, b""):
                log.write(line)
                log.flush()
                if not ready.is_set() and pattern.search(line.decode("utf-8", "replace")):
                    ready.set()
            log.close()

        st._reader = threading.Thread(target=pump, name=f"{kind}-{instance}-log", daemon=True)
        st._reader.start()
        deadline = time.monotonic() + ready_timeout_s
        while not ready.wait(0.1):
            if proc.poll() is not None or time.monotonic() > deadline:
                tail = st.log_tail()
                st.stop()
                raise RealStackUnavailable(f"{kind} instance {instance} did not become ready "
                                           f"(exit {proc.returncode}); last output:\n{tail}")
        return st

    def log_tail(self, n: int = 30) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    @property
    def running(self) -> bool:
        return self.proc.poll() is None

    def stop(self, grace_s: float = 5.0) -> int | None:
        """SIGTERM to the process group, SIGKILL after ``grace_s``; remove a temporary folder."""
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                self.proc.wait(5.0)
        if self._reader is not None:
            self._reader.join(2.0)
        if not self._keep:
            shutil.rmtree(self.folder, ignore_errors=True)
        return self.proc.returncode

    def __enter__(self) -> "RealStack":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
