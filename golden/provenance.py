"""Where a figure was measured: the command, the commit, the machine and the date, which
every target that writes figures (make sim, bench, accept, scenes, lane-size,
bitstream) records under ``provenance``, so ``make results`` can say it."""
import datetime
import os
import platform
import subprocess
import sys
from pathlib import Path

__all__ = ["cpu_name", "provenance"]

ROOT = Path(__file__).resolve().parent.parent


def cpu_name():
    """The processor's model name."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git(*args):
    try:
        out = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=10,
                             stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _command():
    """This process's command line, ``python -m module args`` when run as a module."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    prog = f"python -m {spec.name}" if spec is not None and spec.name else Path(sys.argv[0]).name
    return " ".join([prog] + sys.argv[1:])


def provenance(command=None):
    """``{command, commit, dirty, date, machine: {cpu, cores, memory_gib, python, system}}``:
    ``command`` the command line (default this process's), the checkout's commit (None
    outside a git checkout) and whether tracked files differ from it."""
    commit = _git("rev-parse", "--short=10", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no") if commit else None
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):
        memory = None
    return {"command": command or _command(),
            "commit": commit, "dirty": bool(status),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": {"cpu": cpu_name(), "cores": os.cpu_count(),
                        "memory_gib": None if memory is None else round(memory, 1),
                        "python": platform.python_version(), "system": platform.platform(terse=True)}}
