"""Output files and directories written safely: checked before the work, never deleting what
this program did not write, complete or absent.

* :func:`check_output_dir` runs *before* any work: the target must be a new or empty
  directory, or a previous output of ours (recognised by the :data:`MARKER` file inside it);
  its parent must be writable. A non-empty directory without the marker -- a user's notes,
  ``.``, the parent reached through ``some/dir/..`` -- is refused, never emptied.
* :func:`publish_dir` writes into a temporary sibling and swaps it in with signals held off,
  so that Ctrl-C or SIGTERM leaves either the old output or the new one, and no hidden
  leftovers. Directories get the user's umask (``mkdtemp``'s 0700 is widened).
* :func:`check_output_file` does the same check for one file (the database's ``--out``).
"""
from __future__ import annotations

import contextlib
import os
import shutil
import signal
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

MARKER = ".mfeplan-output"
# what an output of ours held before the marker existed: such a directory is recognised too
LEGACY_FILES = ("summary.json", "trajectory.csv", "trajectory.h5", "report.html")


def _ours(d: Path) -> bool:
    if (d / MARKER).is_file():
        return True
    names = [p.name for p in d.iterdir()]
    return "summary.json" in names and all(n in LEGACY_FILES or (n.endswith(".png") and (d / n).is_file())
                                           for n in names)


class OutputError(ValueError):
    """An output path that cannot or must not be written: says which and what to do."""


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def _writable_dir(d: Path, what: str) -> None:
    if not d.exists():
        try:
            d.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"cannot create {d} for {what}: {exc.strerror}") from None
    if not d.is_dir():
        raise OutputError(f"{d} is not a directory; cannot write {what} there")
    try:
        with tempfile.TemporaryFile(dir=d):
            pass
    except OSError as exc:
        raise OutputError(f"cannot write {what} in {d}: {exc.strerror}; choose a writable place") from None


def check_output_dir(out: Path) -> Path:
    """The absolute output directory, after checking that it may be (re)written."""
    out = Path(os.path.abspath(out))
    cwd = Path.cwd().resolve()
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is an existing file; give a directory")
    if out.is_dir() and any(out.iterdir()) and not _ours(out):
        raise OutputError(f"--out {out} is a non-empty directory that is not an output of mfeplan (no {MARKER} "
                          "inside); nothing there is deleted: choose a new or empty directory")
    if out.resolve() in (cwd, *cwd.parents):
        raise OutputError(f"--out {out} holds the working directory; choose a directory below it")
    _writable_dir(out.parent, f"the output {out.name}")
    return out


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """Defer SIGINT and SIGTERM (main thread only) for a short critical section."""
    sigs = {signal.SIGINT, signal.SIGTERM}
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    except (AttributeError, ValueError):        # no pthread_sigmask, or not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def swap_in(tmp: Path, out: Path) -> None:
    """Replace directory ``out`` (if any) by ``tmp`` atomically, signals held; the old one is removed
    only once the new one is in place. The caller has checked that ``out`` is its own to replace
    (:func:`publish_dir`: an output of ours; :func:`envelope.promote.promote`: an estimator
    directory holding only its two files)."""
    with signals_held():
        old = None
        if out.exists():
            old = out.with_name(f".{out.name}.old.{os.getpid()}")
            os.replace(out, old)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def publish_dir(out: Path, write: Callable[[Path], None]) -> Path:
    """Run ``write(tmp)`` into a fresh sibling of ``out`` and swap it in atomically, replacing
    a previous output of ours only (checked again here)."""
    out = check_output_dir(out)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.new.", dir=out.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        write(tmp)
        (tmp / MARKER).write_text("written by mfeplan; a later run may replace this directory\n")
        swap_in(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out


def check_output_file(out: Path) -> Path:
    """An output file path that may be written: not a directory, in a writable directory."""
    out = Path(os.path.abspath(out))
    if out.is_dir():
        raise OutputError(f"--out {out} is a directory; give a file name such as {out / 'mfe.h5'}")
    _writable_dir(out.parent, out.name)
    if out.exists() and not os.access(out, os.W_OK):
        raise OutputError(f"--out {out} exists and is not writable")
    return out


_SIGNALLED: list[int] = []       # signals received inside sigterm_as_interrupt, not yet raised


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block SIGTERM raises KeyboardInterrupt (as Ctrl-C does), so that every
    ``finally`` runs and the command exits 130 instead of dying with temporary files left.

    A signal that lands inside a compiled solver is swallowed there: CasADi's IPOPT interface
    catches the KeyboardInterrupt and returns ``NonIpopt_Exception_Thrown`` as if the solve had
    failed. Each signal is therefore also recorded, and :func:`raise_if_interrupted` (called after
    every solve) raises it again."""
    def handler(signum, frame):
        _SIGNALLED.append(signum)
        raise KeyboardInterrupt(signal.Signals(signum).name)

    try:
        old = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    except ValueError:                         # not the main thread
        yield
        return
    _SIGNALLED.clear()
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        _SIGNALLED.clear()


def raise_if_interrupted() -> None:
    """Raise KeyboardInterrupt if a signal reached :func:`sigterm_as_interrupt`'s handler and was
    swallowed (by a compiled solver) before it could unwind the program."""
    if _SIGNALLED:
        raise KeyboardInterrupt(signal.Signals(_SIGNALLED[-1]).name)
