"""CasADi functions compiled to C, kept in an on-disk cache by the hash of their code.

CasADi generates self-contained C for a Function, its integrators (``erk``,
``rosenbrock``, zero-crossing events and transitions included) as well; the
system's C compiler turns it into a shared library that ``casadi.external``
loads.  The compiled function computes what the interpreted one does, to the
last bit in the tests (the same operations in the same order), at a fraction
of the cost: CasADi's virtual machine and the integrator's per-step
bookkeeping are what a simulation spends most of its time on.

A library is named by the SHA-256 of the function's serialization (which
fixes its C code), the compiler command and CasADi's version, so a model,
tolerance or window that changes the function compiles once, and every later
run (and every worker of a sweep) loads it.  The cache is
``$HOPPER_OPT_CACHE``, else ``$XDG_CACHE_HOME/hopper-opt``, else
``~/.cache/hopper-opt``.  A library is written under a temporary name and
renamed when complete, so a cache entry is never half-written, whatever runs
at the same time.  The temporary build folder carries the host and process id of
its owner; a process killed while it compiled (a pool worker ended by its parent)
leaves it behind, and the next compilation, or the pool's parent, removes it and
ends the compilers still running in it (:func:`sweep_stale`).
"""

from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import signal
import socket
import subprocess
import tempfile
import warnings
from collections.abc import Sequence
from contextlib import contextmanager
from pathlib import Path

import casadi as ca

from .errors import SimulationError

try:
    import fcntl
except ImportError:  # not on a POSIX system: no stale build folders are swept
    fcntl = None

FLAGS = ("-O2", "-fPIC", "-shared")
# for large straight-line derivative code (the tuner's interval derivatives, 11k-24k
# instructions): -O2 takes 2-4x as long to compile for the same speed within 10-25 %
FLAGS_LARGE = ("-O1", "-fPIC", "-shared")


class CompileError(SimulationError):
    """A function could not be compiled (no C compiler, or the compiler failed).  ``cause``:
    the reason without what varies from function to function (its name), which the
    fallback warns once for (default: the message)."""

    def __init__(self, message: str, cause: str | None = None):
        super().__init__(message)
        self.cause = message if cause is None else cause


def cache_dir() -> Path:
    """The directory of the compiled libraries (created on first use)."""
    env = os.environ.get("HOPPER_OPT_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "hopper-opt"


def c_compiler() -> list[str] | None:
    """The C compiler command: ``$CC``, else the first of cc, gcc, clang on the PATH."""
    env = os.environ.get("CC")
    if env:
        return shlex.split(env)
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return [path]
    return None


# the code generator's options: part of a library's name, as they change its code
CODEGEN_OPTIONS = {"with_header": False}


def c_code(f: ca.Function) -> str:
    """The self-contained C code of f (CasADi's code generator)."""
    cg = ca.CodeGenerator(f"{f.name()}.c", dict(CODEGEN_OPTIONS))
    cg.add(f)
    return cg.dump()


def compiled(f: ca.Function) -> ca.Function:
    """f compiled to C and loaded from the cache; CompileError if that is not possible."""
    return compiled_all([f])[0]


def compiled_all(fs: Sequence[ca.Function], flags: Sequence[str] = FLAGS) -> list[ca.Function]:
    """Each function of fs compiled to C (compiler options ``flags``) and loaded from the
    cache, as :func:`compiled`; the libraries not in the cache yet are compiled at the
    same time (one compiler process per library, at most one per core).  CompileError if
    one cannot be: the libraries that could are kept, nothing half-written is."""
    cc = c_compiler()
    if cc is None:
        raise CompileError("no C compiler found (set CC, or install cc/gcc/clang)")
    try:
        folder = cache_dir()
    except RuntimeError as err:  # no home directory to put it in
        raise CompileError(f"no cache directory (set HOPPER_OPT_CACHE): {err}") from None
    libs, missing = [], {}
    generator = repr(sorted(CODEGEN_OPTIONS.items()))
    for f in fs:
        # named by the function's serialization, which says all its C code does (and is
        # made 3x sooner than the code, which only a library to compile needs)
        parts = [f.serialize(), " ".join(cc), " ".join(flags), ca.__version__, generator]
        key = hashlib.sha256("\0".join(parts).encode()).hexdigest()[:24]
        lib = folder / f"{f.name()}_{key}.so"
        libs.append((f.name(), lib))
        if not lib.exists() and lib not in missing:
            missing[lib] = (f.name(), c_code(f))
    if missing:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            sweep_stale(folder)
            with _build_folder(folder) as tmp:
                _build_all(cc, [(name, code, lib) for lib, (name, code) in missing.items()],
                           tmp, tuple(flags))  # fmt: skip
        except OSError as err:  # a cache directory that cannot be written (permissions, space)
            why = err.strerror or str(err)  # without the temporary names: one warning per cause
            raise CompileError(f"cannot write the compiled library to {folder}: {why}") from None
    return [_load(name, lib) for name, lib in libs]


def _load(name: str, lib: Path) -> ca.Function:
    """The function ``name`` of the library ``lib``; CompileError if it cannot be loaded (a
    damaged cache entry)."""
    try:
        return ca.external(name, str(lib))
    except RuntimeError as err:
        why = str(err).strip().splitlines()[-1] if str(err).strip() else "unreadable"
        raise CompileError(f"the cached library {lib} cannot be loaded ({why}); delete it to "
                           "have it compiled again") from None  # fmt: skip


def _build_all(
    cc: list[str], items: list[tuple[str, str, Path]], tmp: Path, flags: tuple[str, ...] = FLAGS
) -> None:
    """Compile each (name, code, lib) in its own folder under ``tmp``, at most one compiler
    per core at a time, and rename each library that compiled to its ``lib``."""
    width = max(1, os.cpu_count() or 1)
    running: list[tuple[subprocess.Popen, str, Path, Path]] = []
    failures: list[tuple[str, str]] = []  # (message, cause)

    def finish(job) -> None:
        proc, name, out, lib = job
        _, err = proc.communicate()
        if proc.returncode != 0:
            tail = "\n".join(err.strip().splitlines()[-5:])
            failures.append((f"{cc[0]} failed on {name} ({proc.returncode}): {tail}",
                             f"{cc[0]} fails (exit {proc.returncode})"))  # fmt: skip
        else:
            os.replace(out, lib)

    try:
        for i, (name, code, lib) in enumerate(items):
            if len(running) >= width:
                finish(running[0])  # (removed once finished: an interrupt leaves it to be killed)
                running.pop(0)
            folder = tmp / str(i)
            folder.mkdir()
            src, out = folder / f"{name}.c", folder / "lib.so"
            src.write_text(code)
            try:
                # in a session of its own, so that the compiler's own children (cc1, as)
                # can be ended with it
                proc = subprocess.Popen([*cc, *flags, str(src), "-o", str(out), "-lm"],
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                        start_new_session=True)  # fmt: skip
            except OSError as err:
                raise CompileError(f"cannot run the C compiler {cc[0]}: {err}") from None
            running.append((proc, name, out, lib))
            (folder / COMPILER_PID).write_text(str(proc.pid))  # for sweep_stale
        while running:
            finish(running[0])
            running.pop(0)
    finally:
        for proc, *_ in running:  # an error or an interrupt on the way: no compiler left running
            try:
                os.killpg(proc.pid, signal.SIGKILL)  # the driver and what it started
            except OSError:  # already gone
                pass
            proc.wait()
            for pipe in (proc.stdout, proc.stderr):
                if pipe is not None:
                    pipe.close()
    if failures:
        raise CompileError(*failures[0])


TMP_PREFIX = "tmp-"
COMPILER_PID = "compiler.pid"  # in each library's build folder: its compiler's process id
OWNER_LOCK = "owner.lock"  # in a build folder: locked (flock) by its owner while it lives


def _tmp_prefix(pid: int | None = None) -> str:
    """The name start of a build folder of process ``pid`` (this one) on this host."""
    return f"{TMP_PREFIX}{socket.gethostname()}-{os.getpid() if pid is None else pid}-"


@contextmanager
def _build_folder(folder: Path):
    """A new build folder in the cache ``folder``, named by this host and process, its
    OWNER_LOCK held until the folder is removed again (on leaving the block): the lock file
    appears already locked (renamed into place once locked), and a process killed lets go of
    it, so :func:`sweep_stale` can tell a stale folder from a live one whatever the process
    ids say (another PID namespace with this host's name)."""
    tmp = Path(tempfile.mkdtemp(dir=folder, prefix=_tmp_prefix()))
    fd = None
    try:
        if fcntl is not None:
            new = tmp / f".{OWNER_LOCK}"
            fd = os.open(new, os.O_CREAT | os.O_RDWR, 0o600)
            fcntl.flock(fd, fcntl.LOCK_EX)
            os.replace(new, tmp / OWNER_LOCK)
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if fd is not None:
            os.close(fd)  # (the lock with it)


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def _end_compiler(build: Path) -> None:
    """SIGKILL the process group of the compiler that ran in the build folder ``build``, if it
    still runs there: its command line (Linux's /proc) names the source in that folder, so
    no other process is ever ended."""
    try:
        pid = int((build / COMPILER_PID).read_text())
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except (OSError, ValueError):  # no compiler started, it is gone, or no /proc
        return
    if str(build).encode() + b"/" in cmdline:
        try:
            os.killpg(pid, signal.SIGKILL)
        except OSError:
            pass


def _lock_of_stale(entry: Path, mine: str) -> int | None:
    """A file descriptor holding the owner lock of the build folder ``entry`` if that folder
    is stale: named by this host (``mine``: "tmp-<host>-") and a process that does not run
    here, and its lock free (its owner gone, in whatever PID namespace); else None."""
    # "<pid>-<random>" after the prefix (the random part has no "-": another host whose name
    # starts as this one's does not match)
    rest = entry.name[len(mine) :].split("-")
    if not entry.name.startswith(mine) or len(rest) != 2 or not rest[0].isdigit():
        return None
    if fcntl is None or _running(int(rest[0])):
        return None
    try:
        fd = os.open(entry / OWNER_LOCK, os.O_RDWR)
    except OSError:  # no lock (yet, or any more): not known to be stale
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:  # held: its owner runs
        os.close(fd)
        return None
    return fd


def sweep_stale(folder: Path | None = None) -> list[Path]:
    """Remove the build folders in the cache ``folder`` (default :func:`cache_dir`) whose
    owner, a process of this host, no longer runs (killed while it compiled; its lock let
    go), after ending any compiler still running in them.  Returns the folders removed;
    never raises (what cannot be read or removed is left)."""
    removed: list[Path] = []
    try:
        folder = cache_dir() if folder is None else Path(folder)
        mine = _tmp_prefix(0)[: -len("0-")]  # "tmp-<host>-"
        entries = list(folder.iterdir())
    except (OSError, RuntimeError):  # no cache (or no home directory for one)
        return removed
    for entry in entries:
        try:
            fd = _lock_of_stale(entry, mine)
            if fd is None:
                continue
            try:
                for build in entry.iterdir():
                    _end_compiler(build)
                shutil.rmtree(entry, ignore_errors=True)
            finally:
                os.close(fd)
            if not entry.exists():
                removed.append(entry)
        except OSError:  # removed meanwhile (another sweep), or not ours to read
            continue
    return removed


_WARNED: set[str] = set()


def compiled_or_interpreted(fs: Sequence[ca.Function], setting: str, what: str,
                            flags: Sequence[str] = FLAGS) -> list[ca.Function]:  # fmt: skip
    """fs compiled to C (:func:`compiled_all`), or fs themselves where they cannot be, with
    a RuntimeWarning once per reason naming the problem-file ``setting`` that turns the
    compilation off and ``what`` then runs interpreted."""
    try:
        return compiled_all(fs, flags)
    except CompileError as err:
        if f"{setting}: {err.cause}" not in _WARNED:  # once per setting and cause
            _WARNED.add(f"{setting}: {err.cause}")
            warnings.warn(f"{setting}: {err}; {what} run interpreted (slower; {setting}: false "
                          "says so without this warning)", RuntimeWarning, stacklevel=3)  # fmt: skip
        return list(fs)
