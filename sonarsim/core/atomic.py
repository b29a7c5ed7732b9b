"""Atomic file output, the one way every output file of the project is written.

A file is written to a temporary name beside its destination, flushed to disk, then renamed over
it (``os.replace`` is atomic on POSIX), so a failed or interrupted write (an exception, a full
disk, a SIGKILL) leaves the old file intact and no partial file under the destination's name.
The temporary name is short and does not grow with the destination's (``.tmp-`` and 8 random
characters, then the suffix), so any name the file system allows can be written; names that it
does not allow are refused by :func:`check_output_path` before the work starts.
Several outputs that must change together are staged, then renamed under a journal written first
(:func:`publish`; the section of that name below says why and how), and a reader that calls
:func:`finish_interrupted` sees the old set or the new set. Imports neither Warp nor torch.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import re
import shutil
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from sonarsim.core.errors import OutputError
from sonarsim.core.interrupt import held

__all__ = [
    "JOURNAL_FORMAT",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_files",
    "atomic_write_json",
    "atomic_write_text",
    "check_name_lengths",
    "check_output_path",
    "finish_interrupted",
    "journal_path",
    "make_folders",
    "publish",
    "remove_after_writes",
    "remove_made_folders",
    "remove_stale_staging",
    "settle_background_writes",
    "staging_folder",
    "written_together",
]

TEMP_PREFIX = ".tmp-"
"""Start of every temporary file name (``.tmp-XXXXXXXX.tmp``); the destination's name is not in it."""


_UMASK_LOCK = threading.Lock()


def _umask() -> int:
    # Reading the umask means setting it; the lock keeps threads writing at once from reading
    # each other's temporary 0 (and making world-writable files).
    with _UMASK_LOCK:
        mask = os.umask(0)
        os.umask(mask)
    return mask


def _limit(folder: Path, name: str, default: int) -> int:
    try:
        return int(os.pathconf(folder, name))
    except (OSError, ValueError):
        return default


def check_name_lengths(path: str | os.PathLike, *, what: str = "output", staging_bytes: int = 0) -> Path:
    """Refuse a path whose file name, or the name of a folder on it still to be created, is longer
    than its file system allows (``NAME_MAX`` of the nearest existing folder), or whose whole
    path is longer than ``PATH_MAX``.

    Args:
        path: the file or folder that will be written.
        what: how the error names the path (e.g. ``--out``).
        staging_bytes: bytes that the writer's temporary name adds to the final name (0 for the
            files of :func:`atomic_write`, whose temporary names are short).

    Returns:
        ``path`` as a Path.

    Raises:
        OutputError: naming the name that is too long, its length and the limit.
    """
    out = Path(path)
    names, folder = [out.name], out.parent
    while not os.path.lexists(folder) and folder.parent != folder:
        names.append(folder.name)
        folder = folder.parent
    name_max = _limit(folder, "PC_NAME_MAX", 255)
    for index, name in enumerate(names):
        size = len(os.fsencode(name)) + (staging_bytes if index == 0 else 0)
        if size > name_max:
            shown = name if len(name) <= 48 else f"{name[:16]}...{name[-24:]}"
            extra = f" with the {staging_bytes} its temporary name adds" if index == 0 and staging_bytes else ""
            raise OutputError(f"{what}: the name {shown!r} is {size} bytes long{extra}; this file system allows at "
                              f"most {name_max - (staging_bytes if index == 0 else 0)}: choose a shorter name")
    path_max = _limit(folder, "PC_PATH_MAX", 4096)
    size = len(os.fsencode(os.path.abspath(out))) + staging_bytes
    if size >= path_max:
        raise OutputError(f"{what}: the path is {size} bytes long; this system allows at most {path_max - 1}: "
                          "choose a shorter path")
    return out


def check_output_path(path: str | os.PathLike, *, create_parents: bool = True, what: str = "output",
                      companions: tuple[str, ...] = ()) -> Path:
    """Refuse, before any work starts, an output path that cannot be written.

    Args:
        path: the file that will be written.
        create_parents: the folder may be created (its nearest existing ancestor must be writable).
        what: how the error names the path (e.g. ``--out``).
        companions: endings of the files the same command writes beside it, each named
            ``NAME`` + ending for ``path`` = ``NAME.ext`` (e.g. ``(".json", ".train-log.csv")``);
            their names are checked too.

    Returns:
        ``path`` as a Path.

    Raises:
        OutputError: the path is empty, a folder, or its folder is missing (with
            ``create_parents`` off), not a folder, or not writable; a name (its own or a
            companion's) is longer than the file system allows.
    """
    if not str(path).strip():
        raise OutputError(f"{what} is empty; give a file name")
    out = Path(path)
    check_name_lengths(out, what=what)
    for ending in companions:
        check_name_lengths(out.with_name(out.stem + ending), what=f"{what} (and NAME{ending} beside it)")
    if out.is_dir():
        raise OutputError(f"{what} {out}: is a folder; give a file name")
    folder = out.parent
    while not folder.exists():
        if not create_parents:
            raise OutputError(f"{what} {out}: folder {out.parent} does not exist")
        if folder.parent == folder:
            break
        folder = folder.parent
    if not folder.is_dir():
        raise OutputError(f"{what} {out}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"{what} {out}: folder {folder} is not writable")
    return out


def _stage(out: Path, suffix: str = ".tmp") -> str:
    """A new empty temporary file beside ``out`` (parents created); the caller writes and removes it."""
    out.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp = tempfile.mkstemp(dir=out.parent, prefix=TEMP_PREFIX, suffix=suffix)
    os.close(handle)
    return tmp


def _seal(tmp: str) -> None:
    """Flush a written temporary file to disk and give it the usual permissions (0666 less the
    umask; ``mkstemp`` alone makes 0600), ready to be renamed into place."""
    with open(tmp, "rb+") as flushed:
        os.fsync(flushed.fileno())
    os.chmod(tmp, 0o666 & ~_umask())


def atomic_write(path: str | os.PathLike, write: Callable[[str], None], *, suffix: str = ".tmp") -> Path:
    """Call ``write(temporary_path)``, then rename the temporary file to ``path``.

    Parents are created. ``suffix`` ends the temporary name, for writers that infer a format from
    it or append one (``numpy.savez`` adds ``.npz`` to any other name). If ``write`` raises, the
    temporary file is removed and ``path`` is untouched; an ``OSError`` (disk full, read-only
    folder) becomes an :class:`OutputError` naming the path.

    Returns:
        ``path`` as a Path.
    """
    out = Path(path)
    tmp = None
    try:
        with held():  # a Ctrl-C never falls between making the file and naming it for removal
            tmp = _stage(out, suffix)
        write(tmp)
        _seal(tmp)
        os.replace(tmp, out)
    except OSError as exc:
        raise OutputError(f"cannot write {out}: {exc.strerror or exc}") from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
    return out


def atomic_write_files(files: dict[str | os.PathLike, bytes]) -> list[Path]:
    """Write several files all or nothing: every one to a temporary file beside it first, then all
    renamed (renames need no space) under a journal (:func:`publish`). A failure
    while writing leaves every destination untouched; a kill between two renames is finished by the
    next reader or writer (:func:`finish_interrupted`), so a checkpoint's weights
    and its sidecar, which must change together, are always the old pair or the new one.

    Returns:
        The paths, in order.
    """
    staged: list[tuple[str, Path]] = []
    try:
        for path, data in files.items():
            out = Path(path)
            with held():
                staged.append((_stage(out), out))
            Path(staged[-1][0]).write_bytes(data)
            _seal(staged[-1][0])
        publish(staged)  # renamed under a journal: a kill between two renames is finished by the next reader
    except OSError as exc:
        where = staged[-1][1] if staged else Path(next(iter(files), "."))
        raise OutputError(f"cannot write {where}: {exc.strerror or exc}") from None
    finally:
        if not (staged and journal_path(staged).exists()):  # a begun publish keeps its staged files
            for tmp, _ in staged:
                if os.path.exists(tmp):
                    os.unlink(tmp)
    return [out for _, out in staged]


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def atomic_write_json(path: str | os.PathLike, value: Any, *, indent: int | None = 2) -> Path:
    """Write ``value`` as JSON (strict: NaN and infinities are refused) with a final newline."""
    text = json.dumps(value, indent=indent, allow_nan=False) + "\n"
    return atomic_write_text(path, text)


# ---------------------------------------------------------------------------------------------
# Several outputs published at once
# ---------------------------------------------------------------------------------------------
#
# Several outputs published at once: staged in full, then renamed under a journal written first.
#
# One ``os.replace`` is atomic, but a command's outputs are often several paths (a checkpoint's
# weights and sidecar, ``planning evaluate``'s tables, JSON and ``REPRODUCTION.md``, a survey store
# with its XTF files and PNGs), and they often land in a folder that also holds other files (the
# tracked ``results/``), so one rename of one folder cannot publish them. Instead:
#
# 1. every output is staged, written in full and flushed, under a temporary name on the file system
#    of its destination (beside it, or in a :func:`staging_folder`);
# 2. a journal, ``.publish-<digest>.json`` in the journal folder, lists the renames; writing it (itself
#    atomically) is the commit point;
# 3. the renames are made (they need no space), the staging folders removed, the journal last.
#
# A process killed before 2 leaves every destination as it was, and only staging debris, which the
# next :func:`staging_folder` of that name removes. Killed after 2, the renames still to do are made by
# :func:`finish_interrupted` (a roll forward), which the next writer of those outputs and every reader
# call first. A reader thus sees the old set or the new set, never a mix, and never loses both.
#
# Staging folders are locked (``flock`` on the folder, released by the kernel however the process
# ends), so the clean-up of a dead run's staging never removes a live run's. Imports neither Warp nor
# torch.

JOURNAL_FORMAT = "sonarsim.atomic.publish/1"
"""Format tag of a publish journal."""

_JOURNAL = re.compile(r"^\.publish-[0-9a-f]{16}\.json$")
_STAGE_SUFFIX = ".stage"
_NAME_KEPT = 96
"""Characters of a destination's name kept in its staging folder's name (names stay far below 255)."""


def journal_path(moves: Sequence[tuple[str | os.PathLike, str | os.PathLike]], *,
                 journal_folder: str | os.PathLike | None = None) -> Path:
    """The journal :func:`publish` writes for ``moves`` (a name of fixed, short length)."""
    finals = [os.path.abspath(final) for _, final in moves]
    folder = Path(journal_folder) if journal_folder is not None else Path(finals[0]).parent
    digest = hashlib.sha256("\0".join(finals).encode()).hexdigest()[:16]
    return folder / f".publish-{digest}.json"


def _relative(path: Path, folder: Path) -> str:
    return os.path.relpath(os.path.abspath(path), os.path.abspath(folder))


def publish(moves: Sequence[tuple[str | os.PathLike, str | os.PathLike]], *,
            journal_folder: str | os.PathLike | None = None,
            remove: Sequence[str | os.PathLike] = ()) -> list[Path]:
    """Rename every staged path to its destination, all or (after a crash, once finished) none.

    Args:
        moves: (staged path, destination) pairs, each on one file system; a staged folder may
            replace a missing or empty destination folder.
        journal_folder: where the journal goes (default: the first destination's folder); readers
            of these outputs call :func:`finish_interrupted` on it.
        remove: staging folders to delete once every rename is made.

    Returns:
        The destinations, in order.

    Raises:
        OutputError: the journal cannot be written (nothing was renamed) or a rename failed (the
            journal stays, for the next run to finish).
    """
    pairs = [(Path(staged), Path(final)) for staged, final in moves]
    folder = Path(journal_folder) if journal_folder is not None else pairs[0][1].parent
    for parent in dict.fromkeys([folder, *(final.parent for _, final in pairs)]):
        finish_interrupted(parent)  # an older run's renames first, so that they cannot land over ours
    journal = journal_path(pairs, journal_folder=folder)
    record = {"format": JOURNAL_FORMAT,
              "moves": [[_relative(staged, folder), _relative(final, folder)] for staged, final in pairs],
              "remove": [_relative(Path(path), folder) for path in remove]}
    atomic_write_json(journal, record)
    _roll_forward(journal, record)
    return [final for _, final in pairs]


def finish_interrupted(folder: str | os.PathLike) -> list[Path]:
    """Make the renames of any publish in ``folder`` that a killed process left half done.

    Returns:
        The destinations renamed now (empty when nothing was interrupted).

    Raises:
        OutputError: a journal is not readable, or its renames cannot be made (a read-only folder).
    """
    folder = Path(folder)
    try:
        journals = sorted(p for p in folder.iterdir() if _JOURNAL.match(p.name))
    except (FileNotFoundError, NotADirectoryError):
        return []
    except OSError as exc:
        raise OutputError(f"cannot read {folder}: {exc.strerror or exc}") from None
    done: list[Path] = []
    for journal in journals:
        try:
            record = json.loads(journal.read_text(encoding="utf-8"))
            if record.get("format") != JOURNAL_FORMAT:
                raise ValueError(f"format {record.get('format')!r}")
        except FileNotFoundError:
            continue  # finished meanwhile by its own writer
        except (OSError, ValueError, AttributeError) as exc:
            raise OutputError(f"{journal} is not a readable publish journal ({exc}); remove it and run the "
                              "command that wrote those outputs again") from None
        try:
            done += _roll_forward(journal, record)
        except (KeyError, TypeError, ValueError) as exc:
            raise OutputError(f"{journal} is not a readable publish journal ({type(exc).__name__}); remove it and "
                              "run the command that wrote those outputs again") from None
    return done


def _staged_output(source: Path, target: Path) -> bool:
    """Whether ``source`` is a staged form of ``target``: a hidden file beside it (a temporary
    file), or ``S/<path>`` for ``target = S.parent/<path>`` with ``S`` a ``.*.stage`` folder. A
    journal may move only those, so a journal planted beside an output can do nothing that writing
    into that folder could not."""
    if source.parent == target.parent:
        return source.name.startswith(".") and source.name != target.name and not _JOURNAL.match(source.name)
    for stage in source.parents:
        if _is_stage_name(stage.name):
            return target.is_relative_to(stage.parent) and source.relative_to(stage) == target.relative_to(stage.parent)
    return False


def _is_stage_name(name: str) -> bool:
    return name.startswith(".") and name.endswith(_STAGE_SUFFIX) and name not in (".", "..")


def _roll_forward(journal: Path, record: dict) -> list[Path]:
    folder = journal.parent
    moves = [(Path(os.path.normpath(folder / staged)), Path(os.path.normpath(folder / final)))
             for staged, final in record["moves"]]
    removes = [Path(os.path.normpath(folder / path)) for path in record.get("remove", [])]
    wrong = [f"{s} -> {t}" for s, t in moves if not _staged_output(s, t)] + [str(r) for r in removes
                                                                           if not _is_stage_name(r.name)]
    if wrong:
        raise OutputError(f"{journal} lists {wrong[0]}, which is not a staged output; remove the journal and run "
                          "the command that wrote those outputs again")
    done = []
    try:
        for source, target in moves:
            if os.path.lexists(source):  # else: renamed already
                os.replace(source, target)
                done.append(target)
        for path in removes:
            shutil.rmtree(path, ignore_errors=True)
        journal.unlink(missing_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot finish writing the outputs that {journal} lists: {exc.strerror or exc}; "
                          "fix that and run the command again") from None
    return done


def settle_background_writes(timeout_s: float = 10.0) -> None:
    """Wait, at most ``timeout_s``, for the reads and writes zarr still has in flight.

    zarr runs its I/O as tasks on an event loop in a thread of its own, and the calling thread only
    waits for them. A Ctrl-C raised in that wait stops the caller, not the tasks: removing the folder
    they write into then fails them (asyncio prints their traceback at exit, or that they were
    destroyed pending), or zarr's ``mkdir`` makes the folder again after it was removed. So whoever
    removes a folder that zarr may be writing into calls this first, inside :func:`held` (a Ctrl-C
    must not cut the wait short): :func:`remove_after_writes` does both. Nothing happens where zarr
    was never imported (this module does not import it) or its loop is idle.
    """
    sync = sys.modules.get("zarr.core.sync")
    loop = getattr(sync, "loop", [None])[0] if sync is not None else None
    if loop is None or loop.is_closed() or not loop.is_running():
        return
    import asyncio

    async def others_done() -> None:
        tasks = asyncio.all_tasks() - {asyncio.current_task()}
        if tasks:
            await asyncio.wait(tasks, timeout=timeout_s)

    try:
        asyncio.run_coroutine_threadsafe(others_done(), loop).result(timeout_s + 1.0)
    except Exception:  # the loop closed meanwhile, or the tasks outlived the timeout: remove anyway
        pass


def remove_after_writes(folder: str | os.PathLike) -> None:
    """Remove a folder being written (a staging folder) whole: after zarr's writes still in flight into it
    (:func:`settle_background_writes`), and with a Ctrl-C held until it is gone."""
    with held():
        settle_background_writes()
        shutil.rmtree(folder, ignore_errors=True)


@contextlib.contextmanager
def staging_folder(destination: str | os.PathLike, *, journal_folder: str | os.PathLike | None = None,
                   legacy_prefixes: Sequence[str] = ()) -> Iterator[Path]:
    """A new locked staging folder beside ``destination``, removed on exit (unless published).

    First finishes an interrupted publish there (and in ``journal_folder``), then removes the
    staging folders of earlier runs for the same destination whose process is gone (their lock is
    free). On exit the folder is kept only while a journal still lists it (a publish cut short).

    Args:
        destination: the output the folder stages.
        journal_folder: where the journal of its publish goes (default: beside ``destination``).
        legacy_prefixes: name prefixes of staging folders that earlier versions left, also removed.

    Yields:
        The staging folder (on the destination's file system).

    Raises:
        OutputError: the folder cannot be created.
    """
    destination = Path(destination)
    parent = destination.parent
    journals = Path(journal_folder) if journal_folder is not None else parent
    prefix = f".{destination.name[:_NAME_KEPT]}."
    stage, fd = None, None
    try:
        try:
            parent.mkdir(parents=True, exist_ok=True)
            for folder in dict.fromkeys([journals, parent]):
                finish_interrupted(folder)
            remove_stale_staging(parent, prefix, legacy_prefixes=legacy_prefixes)
            with held():  # a Ctrl-C never falls between making the folder and naming it for removal
                stage = Path(tempfile.mkdtemp(prefix=prefix, suffix=_STAGE_SUFFIX, dir=parent))
                fd = os.open(stage, os.O_RDONLY | os.O_DIRECTORY)
        except OSError as exc:
            raise OutputError(f"cannot write {destination}: {exc.strerror or exc}") from None
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        yield stage
    finally:
        with held():  # removed, and its lock released, whatever a Ctrl-C does meanwhile
            if stage is not None and not _journal_lists(stage, journals):  # else its publish was cut short
                remove_after_writes(stage)
            if fd is not None:
                os.close(fd)


def _journal_lists(stage: Path, folder: Path) -> bool:
    """Whether a journal in ``folder`` still names ``stage`` (a publish begun and not finished)."""
    name = _relative(stage, folder)
    for journal in folder.glob(".publish-*.json"):
        try:
            if name in json.loads(journal.read_text(encoding="utf-8")).get("remove", []):
                return True
        except (OSError, ValueError, AttributeError):
            return True  # unreadable: keep the staging for whoever sorts the journal out
    return False


_LEGACY_RANDOM = re.compile(r"^[a-z0-9_]{8}$")
"""The random part of ``tempfile.mkdtemp``'s names: earlier versions staged in ``<prefix>XXXXXXXX``."""


def remove_stale_staging(parent: Path, prefix: str, *, legacy_prefixes: Sequence[str] = ()) -> list[Path]:
    """Remove the unlocked staging folders ``parent/<prefix>*.stage`` (their process is gone), and
    those that earlier versions left, ``parent/<prefix or legacy prefix>XXXXXXXX``."""
    removed = []
    legacy = [path for start in dict.fromkeys([prefix, *legacy_prefixes])
              for path in parent.glob(f"{glob_escape(start)}*") if _LEGACY_RANDOM.match(path.name[len(start):])]
    for path in sorted([*parent.glob(f"{glob_escape(prefix)}*{_STAGE_SUFFIX}"), *legacy]):
        if not path.is_dir() or path.is_symlink():
            continue
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            continue  # a live run's
        else:
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
        finally:
            os.close(fd)
    return removed


def glob_escape(text: str) -> str:
    """``text`` with glob's special characters escaped."""
    return re.sub(r"([*?\[])", r"[\1]", text)


def make_folders(folder: str | os.PathLike) -> list[Path]:
    """Create ``folder`` and its missing parents; returns those created, deepest first, so that a
    failed command can remove them again with :func:`remove_made_folders`."""
    made = []
    path = Path(folder)
    while not path.exists() and path.parent != path:
        made.append(path)
        path = path.parent
    try:
        Path(folder).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create {folder}: {exc.strerror or exc}") from None
    return made


def remove_made_folders(made: Sequence[Path]) -> None:
    """Remove the folders :func:`make_folders` created, where they are still empty."""
    for path in made:
        with contextlib.suppress(OSError):
            path.rmdir()


@contextlib.contextmanager
def written_together(*destinations: str | os.PathLike | None) -> Iterator[list[Path | None]]:
    """Outputs of one command that appear together or not at all: a staged path per destination.

    Yields one path per destination (None stays None), in a locked :func:`staging_folder` beside
    it, with the destination's name (writers that read the suffix see it). The caller writes there
    (a file, or a folder); on a normal exit every staged output is published with :func:`publish`,
    the journal beside the first destination, and with it whatever else its writer put beside the
    staged path (a checkpoint's sidecar). A staged folder whose destination is an existing folder
    is merged into it, entry by entry (``--xtf DIR`` may hold other files). If the block raises,
    nothing is published, no staging is left, and folders made for the outputs are removed.

    Raises:
        OutputError: writing (an ``OSError`` inside the block: a full disk), a staging folder or the
            publish failed.
    """
    finals = [Path(d) for d in destinations if d is not None]
    if not finals:
        yield [None for _ in destinations]
        return
    made: list[Path] = []
    try:
        for final in finals:
            made += make_folders(final.parent)
        with contextlib.ExitStack() as stack:
            stages = {final: stack.enter_context(staging_folder(final, journal_folder=finals[0].parent))
                      for final in finals}
            yield [None if d is None else stages[Path(d)] / Path(d).name for d in destinations]
            moves = []
            for final, stage in stages.items():
                if not os.path.lexists(stage / final.name):
                    raise OutputError(f"{final} was not written")
                for staged in sorted(p for p in stage.iterdir() if not p.name.startswith(".")):
                    target = final.parent / staged.name  # the output, or a companion its writer put beside it
                    if staged.is_dir() and target.is_dir():
                        moves += [(entry, target / entry.name) for entry in sorted(staged.iterdir())]
                    else:
                        moves.append((staged, target))
            publish(moves, journal_folder=finals[0].parent, remove=list(stages.values()))
    except OSError as exc:  # a full disk while the block wrote
        remove_made_folders(made)
        raise OutputError(f"cannot write {finals[0]}: {exc.strerror or exc}") from None
    except BaseException:
        remove_made_folders(made)
        raise
