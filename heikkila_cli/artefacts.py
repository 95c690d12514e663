"""Artefacts: the JSON/YAML files that the steps pass to each other.

Every artefact carries ``kind``, ``schema_version``, ``producer`` and ``inputs`` (see
DESIGN.md). Writing is deterministic (fixed float formatting, stable key order, no
timestamps) and atomic (temporary file in the target directory, then rename). Reading
validates and raises :class:`~heikkila_cli.errors.InputError` with the file name and a
one-line description of what is wrong.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import shutil
import stat
import sys
import threading
import time
from dataclasses import dataclass, field
from itertools import chain
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import orjson
import yaml

from heikkila_cli import __version__
from heikkila_cli.errors import CLOSED_STREAMS, InputError
from heikkila_cli.model.camera import PARAM_NAMES, Sensor
from heikkila_cli.names import artefact_key

SCHEMA_VERSION = 2  # 2: per-view point columns (observations; camera residuals); 1 is still read
FLOAT_DIGITS = 15  # significant digits written for every float
KINDS = (
    "heikkila/observations",
    "heikkila/camera",
    "heikkila/inverse-model",
    "heikkila/ground-truth",
    "heikkila/points",
    "heikkila/summary",
    "heikkila/cross-validation",
)

# ---------------------------------------------------------------------------- generic


def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def input_record(path: str | os.PathLike, digest: str | None = None) -> dict:
    """``{path, sha256}`` for an input file (path as given, POSIX separators); the digest of
    the bytes this process read from it when it did (``-``: standard input)."""
    p = str(path)
    if digest is None:
        digest = _DIGESTS.get(p)
    if digest is None:
        try:
            digest = sha256_file(p)
        except OSError as exc:
            raise InputError(f"cannot read: {exc.strerror or exc}", p) from None
    return {"path": Path(p).as_posix() if p != "-" else "-", "sha256": digest}


def header(kind: str, inputs: Iterable[dict] = ()) -> dict:
    if kind not in KINDS:
        raise ValueError(f"unknown artefact kind {kind!r}")
    return {
        "kind": kind,
        "schema_version": SCHEMA_VERSION,
        "producer": {"tool": "heikkila", "version": __version__},
        "inputs": list(inputs),
    }


def canonical(obj: Any, _packed: list | None = None) -> Any:
    """Plain, deterministic Python data: numpy → lists/floats, floats rounded to 15 digits.

    Non-finite floats become ``None`` (artefacts never hold NaN or inf).  With ``_packed``
    (a list, :func:`dumps`), numeric numpy arrays of one or two dimensions are appended to
    it and replaced by a placeholder; :func:`dumps` formats them all at once as compact
    JSON text.
    """
    t = type(obj)  # the common types first, then their subclasses below
    if t is float:
        if not math.isfinite(obj):
            return None
        x = float(format(obj, f".{FLOAT_DIGITS}g"))
        return 0.0 if x == 0.0 else x
    if t is str or obj is None:
        return obj
    if t is dict:
        return {k if type(k) is str else str(k): canonical(v, _packed) for k, v in obj.items()}
    if isinstance(obj, dict):
        return {str(k): canonical(v, _packed) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [canonical(v, _packed) for v in obj]
    if isinstance(obj, np.ndarray):
        if _packed is not None and obj.ndim in (1, 2) and obj.dtype.kind in "fiu":
            # rows of width 0 are written here (the compiled formatting packs width ≥ 1)
            empty_rows = obj.ndim == 2 and obj.shape[1] == 0 and obj.shape[0] > 0
            _packed.append("[" + ",".join(["[]"] * obj.shape[0]) + "]" if empty_rows else obj)
            return f"\x00{len(_packed) - 1}\x00"
        return canonical(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        if not math.isfinite(x):
            return None
        x = float(format(x, f".{FLOAT_DIGITS}g"))
        return 0.0 if x == 0.0 else x  # no "-0.0"
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, Path):
        return obj.as_posix()
    raise TypeError(f"cannot serialise {type(obj).__name__}")


def is_yaml_path(path: str | os.PathLike) -> bool:
    return str(path).lower().endswith((".yaml", ".yml"))


def yaml_text(data: Any, allow_unicode: bool = True) -> str:
    """Plain data as YAML text that reads back the same under YAML 1.2 and 1.1: a string
    either would type (``1e5``, ``0o20``, ``yes``, ``020``) is quoted."""
    return yaml.dump(data, Dumper=_CoreDumper, sort_keys=False, default_flow_style=None, allow_unicode=allow_unicode,
                     width=100)


def dumps(obj: Any, yaml_format: bool = False) -> str:
    if yaml_format:
        return yaml_text(canonical(obj))
    packed: list[str] = []
    text = orjson.dumps(canonical(obj, packed), option=orjson.OPT_INDENT_2).decode("utf-8") + "\n"
    if packed:  # numeric arrays: compact, one line each
        from heikkila_cli.numtext import json_lists

        arrays = [a for a in packed if not isinstance(a, str)]
        texts = iter(json_lists(arrays))
        packed = [a if isinstance(a, str) else next(texts) for a in packed]
        text = _PACKED.sub(lambda m: packed[int(m.group(1))], text)
    return text


_PACKED = re.compile(r'"\\u0000(\d+)\\u0000"')




# ---------------------------------------------------------------------------- the write path
#
# Every file this tool writes goes through write_bytes(): '-' and the standard streams are
# written as streams, an open descriptor named /dev/fd/N is written into (as the shell
# opened it: appending, a pipe), special files (character devices, FIFOs) are written directly, a
# symbolic link is followed and its target replaced, and a regular file is replaced
# atomically (temporary file in the same directory, fsync, rename), keeping the mode of the
# file it replaces; a new file gets 0666 minus the umask. Every command declares its inputs
# and outputs to check_files() first: an output that is one of the inputs (same file, by
# device and inode, or by resolved path when it does not exist yet) is refused.

_STREAMS = {"/dev/stdout": 1, "/dev/fd/1": 1, "/proc/self/fd/1": 1,
            "/dev/stderr": 2, "/dev/fd/2": 2, "/proc/self/fd/2": 2}
# an open descriptor the caller passed (``-o /dev/fd/3 3>>log``, ``-o >(wc -c)``): written
# into as the shell opened it (appending, a pipe), never replaced by another file
_FD_PATH = re.compile(r"^/(?:dev/fd|proc/self/fd)/([0-9]{1,9})$")


def _descriptor(path: str) -> int | None:
    """The file descriptor an output path names (other than stdout and stderr), else None."""
    m = _FD_PATH.match(path)
    return int(m.group(1)) if m and path not in _STREAMS else None


def _check_descriptor(fd: int, path: str, label: str = "") -> None:
    import fcntl

    try:
        flags = fcntl.fcntl(fd, fcntl.F_GETFL)
    except OSError:
        raise InputError(f"{label}file descriptor {fd} is not open", path) from None
    if flags & os.O_ACCMODE == os.O_RDONLY:
        raise InputError(f"{label}file descriptor {fd} is not open for writing", path)


def display_path(path) -> str:
    """A path as text for messages: undecodable bytes of a file name shown as \\xNN."""
    s = os.fspath(path)
    if isinstance(s, bytes):
        return s.decode("utf-8", "backslashreplace")
    return s.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def check_path_name(path) -> str:
    """The path as a str; a name that is not valid UTF-8 is refused (exit 2): it cannot be
    recorded in an artefact."""
    s = os.fspath(path)
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        raise InputError("file name is not valid UTF-8 (rename the file)", display_path(s)) from None
    return s


def _umask() -> int:
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


def file_identity(path: str) -> tuple:
    """What names a file: (device, inode) when it exists, else its resolved path."""
    if path == "-":
        try:
            st = os.fstat(0)
        except OSError:
            return ("stdin",)
        return ("inode", st.st_dev, st.st_ino) if stat.S_ISREG(st.st_mode) else ("stdin",)
    try:
        st = os.stat(path)
        return ("inode", st.st_dev, st.st_ino)
    except (OSError, ValueError):
        return ("path", os.path.realpath(path))


def _output_target(p: str, label: str = "") -> tuple[str, os.stat_result | None]:
    """The file an output path writes (symbolic links followed, all of them: the target is
    replaced, never the link) and its stat, None when it does not exist yet; a directory is
    refused (exit 2)."""
    real = os.path.realpath(p)
    try:
        st = os.stat(real)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise InputError(f"{label}cannot write: {exc.strerror or exc}", p) from None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise InputError(f"{label}is a directory, expected an output file name", p)
    return real, st


def check_output_path(path: str, what: str = "") -> None:
    """Fail early (exit 2) when an output path cannot be written, before any work."""
    p = check_path_name(path)
    if p == "-" or p in _STREAMS:
        fd = _STREAMS.get(p, 1)
        if fd in CLOSED_STREAMS:
            name = "standard output" if fd == 1 else "standard error"
            raise InputError(f"{what + ': ' if what else ''}{name} is closed: nothing would receive the output", p)
        return
    label = f"{what}: " if what else ""
    fd = _descriptor(p)
    if fd is not None:
        _check_descriptor(fd, p, label)
        return
    real, st = _output_target(p, label)
    if st is not None and not stat.S_ISREG(st.st_mode):
        if not os.access(real, os.W_OK):
            raise InputError(f"{label}not writable", p)
        return  # a device or FIFO: written directly
    parent = os.path.dirname(real) or "."
    if not os.path.isdir(parent):
        raise InputError(f"{label}output directory does not exist", p)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{label}output directory is not writable", p)


def check_files(inputs: Iterable = (), outputs: Iterable = ()) -> None:
    """The one check every command makes before any work: each output can be written, no
    output is one of the inputs (exit 2 naming both), no two outputs name one file, and
    at most one input is stdin and at most one output stdout.

    ``inputs``/``outputs``: paths, or (path, label) pairs where the label names the option.
    Non-regular outputs (devices, FIFOs) cannot destroy an input and are not compared."""
    def norm(items):
        out = []
        for it in items:
            if it is None:
                continue
            path, label = (it if isinstance(it, tuple) else (it, ""))
            if path is None:
                continue
            out.append((check_path_name(path), label))
        return out

    ins, outs = norm(inputs), norm(outputs)
    if sum(1 for p, _ in ins if p == "-") > 1:
        raise InputError("standard input ('-') can be read only once; give the other inputs as files")
    if sum(1 for p, _ in outs if p == "-") > 1:
        raise InputError("only one output can go to standard output ('-')")
    for p, label in outs:
        check_output_path(p, label)
    in_ids: dict[tuple, str] = {}
    for p, _ in ins:
        ident = file_identity(p)
        if ident != ("stdin",):
            in_ids.setdefault(ident, p)
    seen: dict[tuple, str] = {}
    for p, label in outs:
        if p == "-" or p in _STREAMS:
            continue
        try:
            st = os.stat(p)
            if not stat.S_ISREG(st.st_mode):
                continue
        except OSError:
            pass
        ident = file_identity(p)
        if ident in in_ids:
            src = in_ids[ident]
            raise InputError(
                f"{label + ' ' if label else ''}output would overwrite the input "
                f"{display_path(src) if src != '-' else '- (standard input)'} (the same file)", p)
        if ident in seen:
            raise InputError(f"two outputs name the same file ({display_path(seen[ident])} and {display_path(p)})", p)
        seen[ident] = p


def check_regular_inputs(paths: Iterable[str]) -> None:
    """Refuse (exit 2) an input that exists but is not a regular file: reading a FIFO or a
    device can block forever. Missing files are left to the caller."""
    for p in paths:
        check_path_name(p)
        try:
            st = os.stat(p)
        except OSError:
            continue
        if stat.S_ISDIR(st.st_mode):
            raise InputError("is a directory, expected a file", p)
        if not stat.S_ISREG(st.st_mode):
            raise InputError("not a regular file (a FIFO or device?)", p)


# temporary files (and scratch directories) being written right now: removed by
# remove_temporaries() when a signal ends the process before the normal cleanup can run.
# Worker threads make them too (undistort's images): the registry has a lock, and a thread
# creating one is marked busy for as long as it creates and writes it (creating_temporary),
# so the handler, which runs in the main thread, waits for those writes to end before it
# removes everything, and once it has begun no thread starts another.
_TEMPORARIES: set[str] = set()
_TEMPORARY_DIRS: set[str] = set()
_REGISTRY_LOCK = threading.Lock()
_BUSY: dict[int, int] = {}  # thread → temporaries it is creating now
_CLOSING = False  # a signal handler has begun removing the temporaries
CLOSING_WAIT_S = 5.0  # how long the handler waits for other threads' writes to end
PROCESS_START = time.time()  # a temporary of ours older than this was left by another process


def register_temporary(path: str) -> None:
    with _REGISTRY_LOCK:
        _TEMPORARIES.add(str(path))


def unregister_temporary(path: str) -> None:
    with _REGISTRY_LOCK:
        _TEMPORARIES.discard(str(path))


def register_temporary_dir(path: str) -> None:
    """A scratch directory removed, with everything in it, on a signal."""
    with _REGISTRY_LOCK:
        _TEMPORARY_DIRS.add(str(path))


def unregister_temporary_dir(path: str) -> None:
    with _REGISTRY_LOCK:
        _TEMPORARY_DIRS.discard(str(path))


def _leave(me: int) -> None:
    with _REGISTRY_LOCK:
        n = _BUSY.pop(me, 1) - 1
        if n > 0:
            _BUSY[me] = n


@contextlib.contextmanager
def creating_temporary(target: str, keep_extension: bool = False):
    """A fresh registered temporary name beside ``target`` (:func:`temporary_name`), this
    thread marked busy while the block creates and writes the file; after a signal, a
    thread other than the handler's waits here for the process to end."""
    me = threading.get_ident()
    with _REGISTRY_LOCK:
        _BUSY[me] = _BUSY.get(me, 0) + 1
    try:
        if _CLOSING and me != threading.main_thread().ident:  # (busy first, then this test: see remove_temporaries)
            _leave(me)
            me = None
            threading.Event().wait()  # the handler is ending the process
        yield temporary_name(target, keep_extension)
    finally:
        if me is not None:
            _leave(me)


def remove_temporaries() -> None:
    """Delete every registered temporary file and scratch directory, once the other threads'
    writes in progress have ended (safe to call from a signal handler: it takes no lock)."""
    global _CLOSING
    _CLOSING = True
    me = threading.get_ident()
    deadline = time.monotonic() + CLOSING_WAIT_S
    while time.monotonic() < deadline:
        try:
            if not [t for t, n in list(_BUSY.items()) if n > 0 and t != me]:
                break
        except RuntimeError:  # changed while being read
            pass
        time.sleep(0.005)
    for p in list(_TEMPORARIES):
        try:
            os.unlink(p)
        except OSError:
            pass
    _TEMPORARIES.clear()
    for d in list(_TEMPORARY_DIRS):
        shutil.rmtree(d, ignore_errors=True)
    _TEMPORARY_DIRS.clear()


_TMP_TOKEN = re.compile(r"^\.(?P<base>.+)\.[0-9a-f]{12}\.tmp(?P<ext>\.[^.]+)?$")


def sweep_stale_temporaries(directory: str, names: Iterable[str], older_than: float | None = None) -> None:
    """Remove the temporary files of the files ``names`` (``.NAME.RANDOM.tmp`` and
    ``.BASE.RANDOM.tmp.EXT``) that a process killed by SIGKILL, which no handler can catch,
    left in ``directory``; with ``older_than`` (a time) only those modified before it."""
    wanted = set(names)
    try:
        entries = os.listdir(directory)
    except OSError:
        return
    for f in entries:
        m = _TMP_TOKEN.match(f)
        if not m or m.group("base") + (m.group("ext") or "") not in wanted:
            continue
        p = os.path.join(directory, f)
        try:
            if older_than is not None and os.lstat(p).st_mtime >= older_than:
                continue
            os.unlink(p)
        except OSError:
            pass


def temporary_name(target: str, keep_extension: bool = False) -> str:
    """A fresh hidden name beside ``target`` (``.NAME.RANDOM.tmp``, or ``.BASE.RANDOM.tmp.EXT``
    for writers that choose the format by the extension), registered for removal on a
    signal *before* the file exists, so that no signal can leave it behind."""
    directory, name = os.path.split(target)
    token = os.urandom(6).hex()
    if keep_extension:
        base, ext = os.path.splitext(name)
        tmp_name = f".{base}.{token}.tmp{ext}"
    else:
        tmp_name = f".{name}.{token}.tmp"
    tmp = os.path.join(directory, tmp_name)
    register_temporary(tmp)
    return tmp


def _write_stream(fd: int, data: bytes) -> None:
    try:
        _write_stream_fd(fd, data)
    except BrokenPipeError:
        raise
    except OSError as exc:
        raise InputError(f"cannot write: {exc.strerror or exc}", "-" if fd == 1 else "/dev/stderr") from None


def _write_stream_fd(fd: int, data: bytes) -> None:
    stream = {1: sys.stdout, 2: sys.stderr}.get(fd)
    if stream is not None:
        stream.flush()
        buf = getattr(stream, "buffer", None)
        if buf is not None:
            buf.write(data)
            buf.flush()
            return
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` by the rules above; ``-`` is stdout."""
    p = check_path_name(path)
    if p == "-" or p in _STREAMS:
        _write_stream(_STREAMS.get(p, 1), data)
        return
    fd = _descriptor(p)
    if fd is not None:
        _check_descriptor(fd, p)
        try:
            _write_stream(fd, data)
        except OSError as exc:
            raise InputError(f"cannot write: {exc.strerror or exc}", p) from None
        return
    real, st = _output_target(p)
    if st is not None and not stat.S_ISREG(st.st_mode):
        try:  # a character device or FIFO: write into it, never replace it
            with open(real, "wb") as fh:
                fh.write(data)
        except OSError as exc:
            raise InputError(f"cannot write: {exc.strerror or exc}", p) from None
        return
    directory = os.path.dirname(real) or "."
    if not os.path.isdir(directory):
        raise InputError("output directory does not exist", p)
    mode = stat.S_IMODE(st.st_mode) if st is not None else (0o666 & ~_umask())
    with creating_temporary(real) as tmp:
        _write_replacing(p, real, st, mode, tmp, data)


def _write_replacing(p: str, real: str, st, mode: int, tmp: str, data: bytes) -> None:
    """The atomic replacement of a regular file ``real`` by ``data`` through ``tmp``."""
    try:
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o600)
        except OSError as exc:
            raise InputError(f"cannot write: {exc.strerror or exc}", p) from None
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fchmod(fh.fileno(), mode)
                if st is not None and (st.st_uid, st.st_gid) != (os.geteuid(), os.getegid()):
                    try:  # keep the owner when we may (root)
                        os.fchown(fh.fileno(), st.st_uid, st.st_gid)
                    except OSError:
                        pass
                os.fsync(fh.fileno())
            os.replace(tmp, real)
        except OSError as exc:
            _unlink_quietly(tmp)
            raise InputError(f"cannot write: {exc.strerror or exc}", p) from None
        except BaseException:
            _unlink_quietly(tmp)
            raise
    finally:
        unregister_temporary(tmp)


def commit_temporary(tmp: str, target: str) -> None:
    """Put a finished temporary file (written by another library, e.g. cv2.imwrite, at
    :func:`temporary_name`) in place of ``target`` by the rules of :func:`write_bytes`."""
    try:
        real = os.path.realpath(target)
        try:
            st = os.stat(real)
        except FileNotFoundError:
            st = None
        if st is not None and not stat.S_ISREG(st.st_mode):
            with open(tmp, "rb") as fh:
                data = fh.read()
            write_bytes(real, data)
            _unlink_quietly(tmp)
            return
        os.chmod(tmp, stat.S_IMODE(st.st_mode) if st is not None else (0o666 & ~_umask()))
        os.replace(tmp, real)
    except OSError as exc:
        _unlink_quietly(tmp)
        raise InputError(f"cannot write: {exc.strerror or exc}", target) from None
    finally:
        unregister_temporary(tmp)


def _unlink_quietly(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write UTF-8 text by :func:`write_bytes`; ``-`` writes to stdout."""
    write_bytes(path, text.encode("utf-8"))


# the names the commands have always used
atomic_write_text = write_text
atomic_write_bytes = write_bytes


def write_artefact(path: str | os.PathLike, obj: dict) -> None:
    """Write an artefact as YAML (``.yaml``/``.yml``) or JSON (anything else, ``-``)."""
    write_text(path, dumps(obj, yaml_format=is_yaml_path(path)))


# ---------------------------------------------------------------------------- the input path

# sha256 of what was actually read, per path as given (so that '-' has one, and the record
# matches the bytes used even if the file changes afterwards)
_DIGESTS: dict[str, str] = {}
_STDIN: bytes | None = None


def read_bytes(path: str | os.PathLike, regular_only: bool = False) -> bytes:
    """Read a file (``-`` is stdin, read once) with one-line errors. ``regular_only``
    refuses FIFOs and devices (which may block forever)."""
    global _STDIN
    p = check_path_name(path)
    if p == "-":
        if _STDIN is None:
            _STDIN = sys.stdin.buffer.read()
        data = _STDIN
    else:
        try:
            st = os.stat(p)
        except FileNotFoundError:
            raise InputError("no such file", p) from None
        except OSError as exc:
            raise InputError(f"cannot read: {exc.strerror or exc}", p) from None
        if stat.S_ISDIR(st.st_mode):
            raise InputError("is a directory, expected a file", p)
        if regular_only and not stat.S_ISREG(st.st_mode):
            raise InputError("not a regular file (a FIFO or device?)", p)
        try:
            with open(p, "rb") as fh:
                data = fh.read()
        except OSError as exc:
            raise InputError(f"cannot read: {exc.strerror or exc}", p) from None
    _DIGESTS[p] = sha256_bytes(data)
    return data


def read_text(path: str | os.PathLike) -> str:
    """Read a UTF-8 text file (``-`` is stdin) with one-line errors; a byte-order mark is
    dropped."""
    p = str(path)
    return decode_text(read_bytes(p), p)


def decode_text(data: bytes, path: str) -> str:
    """The UTF-8 text of a file's bytes (a byte-order mark dropped); errors name ``path``."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"not UTF-8 text (byte {exc.start})", path) from None
    return text[1:] if text.startswith("\ufeff") else text


# YAML 1.2 core schema (https://yaml.org/spec/1.2.2/#1032-tag-resolution): what a plain
# scalar means. PyYAML implements YAML 1.1, where 020 is octal 16, 8:30 is 510, yes/on are
# true and 2001-01-01 a date; under the core schema those are 20 and strings.
_CORE_RESOLVERS = (
    ("tag:yaml.org,2002:null", r"^(?:~|null|Null|NULL|)$", ["~", "n", "N", ""]),
    ("tag:yaml.org,2002:bool", r"^(?:true|True|TRUE|false|False|FALSE)$", list("tTfF")),
    ("tag:yaml.org,2002:int", r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$", list("-+0123456789")),
    ("tag:yaml.org,2002:float",
     r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$",
     list("-+0123456789.")),
)
MAX_YAML_ALIAS_NODES = 100_000  # nodes that aliases may add when expanded (a billion-laughs file adds 10⁹)


class _AliasLimit(yaml.YAMLError):
    """YAML aliases beyond what an artefact or config can mean (see MAX_YAML_ALIAS_NODES)."""


class _CoreResolver(yaml.resolver.BaseResolver):
    """The YAML 1.2 core schema's plain scalars (no merge keys, no timestamps)."""


for _tag, _regexp, _first in _CORE_RESOLVERS:
    _CoreResolver.add_implicit_resolver(_tag, re.compile(_regexp), _first)


class _CoreConstructor(yaml.constructor.SafeConstructor):
    """Integers and floats as the core schema writes them (``0o`` octal, ``0x`` hex, no
    underscores, no sexagesimal)."""

    def construct_yaml_int(self, node):
        value = self.construct_scalar(node)
        if value.startswith(("0o", "0x")):
            return int(value[2:], 8 if value[1] == "o" else 16)
        return int(value, 10)

    def construct_yaml_float(self, node):
        value = self.construct_scalar(node)
        low = value.lower()
        if low.endswith((".inf", ".nan")):
            return -math.inf if low.startswith("-") else (math.nan if low.endswith("nan") else math.inf)
        return float(value)


_CoreConstructor.add_constructor("tag:yaml.org,2002:int", _CoreConstructor.construct_yaml_int)
_CoreConstructor.add_constructor("tag:yaml.org,2002:float", _CoreConstructor.construct_yaml_float)


class _StrictLoader(yaml.reader.Reader, yaml.scanner.Scanner, yaml.parser.Parser, yaml.composer.Composer,
                    _CoreConstructor, _CoreResolver):
    """The safe loader under the YAML 1.2 core schema, plus: a duplicate key is an error,
    and aliases may not expand to more than ``MAX_YAML_ALIAS_NODES`` nodes (nor refer to
    themselves)."""

    def __init__(self, stream):
        yaml.reader.Reader.__init__(self, stream)
        yaml.scanner.Scanner.__init__(self)
        yaml.parser.Parser.__init__(self)
        yaml.composer.Composer.__init__(self)
        _CoreConstructor.__init__(self)
        _CoreResolver.__init__(self)
        self.alias_nodes = 0

    def compose_document(self):
        node = super().compose_document()
        if self.alias_nodes and _has_cycle(node):
            raise _AliasLimit("an alias refers to the node that holds it (a recursive structure)")
        return node

    def compose_node(self, parent, index):
        if self.check_event(yaml.events.AliasEvent):
            anchor = self.peek_event().anchor
            node = self.anchors.get(anchor)
            if node is not None:
                self.alias_nodes += _expanded_size(node)
                if self.alias_nodes > MAX_YAML_ALIAS_NODES:
                    line = self.peek_event().start_mark.line + 1
                    raise _AliasLimit(f"aliases expand to more than {MAX_YAML_ALIAS_NODES} nodes at line {line} "
                                      "(the limit on alias expansion)")
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    dup = key in seen
                except TypeError:
                    continue  # unhashable: the constructor reports it
                if dup:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r}", key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep)


def _children(n) -> list:
    if isinstance(n, yaml.ScalarNode):
        return []
    return [x for kv in n.value for x in kv] if isinstance(n, yaml.MappingNode) else list(n.value)


def _expanded_size(node) -> int:
    """How many nodes ``node`` stands for with its aliases expanded (a node shared by
    aliases counted each time, as a reader of the expanded data sees it)."""
    sizes: dict[int, int] = {}
    stack = [(node, False)]
    while stack:
        n, done = stack.pop()
        if done:
            sizes[id(n)] = 1 + sum(sizes[id(k)] for k in _children(n))
        elif id(n) not in sizes:
            stack.append((n, True))
            stack.extend((k, False) for k in _children(n) if id(k) not in sizes)
    return sizes[id(node)]


def _has_cycle(root) -> bool:
    """Whether a composed document refers to itself (an alias inside its own anchor)."""
    state: dict[int, bool] = {}  # id → finished
    stack = [(root, False)]
    while stack:
        n, done = stack.pop()
        if done:
            state[id(n)] = True
            continue
        if id(n) in state:
            if not state[id(n)]:
                return True
            continue
        state[id(n)] = False
        stack.append((n, True))
        for k in _children(n):
            if state.get(id(k)) is False:
                return True
            if id(k) not in state:
                stack.append((k, False))
    return False


class _CoreDumper(yaml.SafeDumper):
    """The safe dumper, which quotes every string YAML 1.1 would type, also quoting those
    the 1.2 core schema would (its resolvers are consulted after 1.1's)."""


for _tag, _regexp, _first in _CORE_RESOLVERS:
    _CoreDumper.add_implicit_resolver(_tag, re.compile(_regexp), _first)


def _no_duplicate_keys(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r}")
        out[k] = v
    return out


def parse_yaml(text: str):
    return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass


def load_data(path: str | os.PathLike, text: str | None = None) -> Any:
    """Parse a JSON or YAML file with the safe loader; errors name the file and line."""
    p = str(path)
    if text is None:
        text = read_text(p)
    if not text.strip():
        raise InputError("file is empty", p)
    try:
        if is_yaml_path(p):
            return parse_yaml(text)
        try:
            return json.loads(text, parse_constant=_reject_constant, object_pairs_hook=_no_duplicate_keys)
        except json.JSONDecodeError:
            # not JSON: YAML is a superset in practice, try it (safe loader only)
            return parse_yaml(text)
    except yaml.constructor.ConstructorError as exc:
        line = f" at line {exc.problem_mark.line + 1}" if exc.problem_mark else ""
        if "duplicate key" in str(exc.problem):
            raise InputError(f"{exc.problem}{line}", p) from None
        raise InputError(f"YAML tag not allowed{line}: {exc.problem}", p) from None
    except _AliasLimit as exc:
        raise InputError(str(exc), p) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" at line {mark.line + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "malformed"
        raise InputError(f"not valid JSON or YAML{line}: {problem}", p) from None
    except RecursionError:
        raise InputError("nested too deeply to be an artefact or config", p) from None
    except ValueError as exc:
        raise InputError(str(exc), p) from None


def _reject_constant(name: str):
    raise ValueError(f"{name} is not allowed in an artefact")


def read_artefact(path: str | os.PathLike, kind: str | tuple[str, ...], text: str | None = None,
                  data: Any = None) -> dict:
    """Load an artefact (or take ``data``, already parsed from it) and check its kind and
    schema version."""
    p = str(path)
    if data is None:
        data = load_data(p, text)
    kinds = (kind,) if isinstance(kind, str) else tuple(kind)
    if not isinstance(data, dict):
        raise InputError(f"expected a {kinds[0]} artefact (a mapping), got {type(data).__name__}", p)
    got = data.get("kind")
    if got is None:
        raise InputError(f"missing key 'kind' (expected {' or '.join(kinds)})", p)
    if got not in kinds:
        raise InputError(f"wrong kind {got!r}, expected {' or '.join(kinds)}", p)
    version = data.get("schema_version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise InputError("missing or non-integer 'schema_version'", p)
    if version > SCHEMA_VERSION:
        raise InputError(
            f"schema_version {version} is newer than this heikkila ({__version__}) reads ({SCHEMA_VERSION})", p
        )
    if version < 1:
        raise InputError(f"invalid schema_version {version}", p)
    return data


# ---------------------------------------------------------------------------- validation helpers


class Checker:
    """Small helpers that raise InputError naming the file and the key."""

    def __init__(self, path: str):
        self.path = path

    def fail(self, key: str, message: str):
        raise InputError(f"{key}: {message}", self.path)

    def get(self, obj: dict, key: str, where: str, types=None, required=True, default=None):
        if not isinstance(obj, dict):
            self.fail(where, "expected a mapping")
        if key not in obj or obj[key] is None:
            if required:
                self.fail(f"{where}.{key}" if where else key, "missing")
            return default
        value = obj[key]
        if types is not None:
            allowed = types if isinstance(types, tuple) else (types,)
            if not isinstance(value, allowed) or (isinstance(value, bool) and bool not in allowed):
                name = f"{where}.{key}" if where else key
                self.fail(name, f"expected {_type_name(types)}, got {type(value).__name__}")
        return value

    def number(self, value, key: str, positive=False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"expected a number, got {type(value).__name__}")
        x = float(value)
        if not math.isfinite(x):
            self.fail(key, "not a finite number")
        if abs(x) > 1e12:
            self.fail(key, f"number out of range ({value!r})")
        if positive and x <= 0:
            self.fail(key, f"expected a positive number, got {value!r}")
        return x

    def vector(self, value, key: str, length: int, positive=False) -> np.ndarray:
        if not isinstance(value, (list, tuple)) or len(value) != length:
            self.fail(key, f"expected {length} numbers")
        return np.array([self.number(v, f"{key}[{i}]", positive) for i, v in enumerate(value)])


def _type_name(types) -> str:
    if isinstance(types, tuple):
        return " or ".join(_type_name(t) for t in types)
    return {dict: "a mapping", list: "a list", str: "a string", int: "an integer", float: "a number"}.get(
        types, getattr(types, "__name__", str(types))
    )


# ---------------------------------------------------------------------------- camera config


def sensor_from_config(cfg: dict, path: str, where: str = "") -> Sensor:
    """A :class:`Sensor` from a camera config mapping (``image_size``, ``sensor_size_mm``,
    ``nominal_focal_mm``, ``name``)."""
    c = Checker(path)
    pre = f"{where}." if where else ""
    if not isinstance(cfg, dict):
        c.fail(where or "camera", "expected a mapping")
    size = c.vector(c.get(cfg, "image_size", where), f"{pre}image_size", 2, positive=True)
    if np.any(size != np.round(size)) or np.any(size > 1e6):
        c.fail(f"{pre}image_size", "expected two whole numbers of pixels")
    chip = c.vector(c.get(cfg, "sensor_size_mm", where), f"{pre}sensor_size_mm", 2, positive=True)
    pitch = chip / size
    if np.any(pitch < PIXEL_PITCH_MM[0]) or np.any(pitch > PIXEL_PITCH_MM[1]):
        c.fail(f"{pre}sensor_size_mm", f"{chip[0]:g} × {chip[1]:g} mm for {int(size[0])} × {int(size[1])} px is a pixel "
               f"pitch of {pitch[0] * 1000:.3g} × {pitch[1] * 1000:.3g} µm, outside {PIXEL_PITCH_MM[0] * 1000:g} … "
               f"{PIXEL_PITCH_MM[1] * 1000:g} µm (the sensor size is in mm)")
    focal = cfg.get("nominal_focal_mm")
    focal = None if focal is None else c.number(focal, f"{pre}nominal_focal_mm", positive=True)
    if focal is not None and not (FOCAL_MM[0] <= focal <= FOCAL_MM[1]):
        c.fail(f"{pre}nominal_focal_mm", f"{focal:g} mm is outside {FOCAL_MM[0]:g} … {FOCAL_MM[1]:g} mm")
    name = cfg.get("name", "")
    if not isinstance(name, str):
        c.fail(f"{pre}name", "expected a string")
    return Sensor((int(size[0]), int(size[1])), (float(chip[0]), float(chip[1])), focal, name)


def sensor_to_config(sensor: Sensor) -> dict:
    d = {
        "name": sensor.name,
        "image_size": [int(sensor.image_size[0]), int(sensor.image_size[1])],
        "sensor_size_mm": [float(sensor.sensor_size_mm[0]), float(sensor.sensor_size_mm[1])],
        "nominal_focal_mm": sensor.nominal_focal_mm,
        "Du_px_per_mm": sensor.Du,
        "Dv_px_per_mm": sensor.Dv,
    }
    return d


CAMERA_CONFIG_KEYS = ("name", "image_size", "sensor_size_mm", "nominal_focal_mm", "description",
                      "Du_px_per_mm", "Dv_px_per_mm")
PIXEL_PITCH_MM = (1e-4, 1.0)  # 0.1 µm … 1 mm (1 mm: "sensor size unknown", D = 1 px/mm)
FOCAL_MM = (1e-3, 1e5)


def load_camera_config(path: str) -> Sensor:
    """Read a camera config YAML (``configs/cameras/*.yaml``); unknown keys are errors."""
    return sensor_from_config_file(path, read_text(path))


def sensor_from_config_file(path: str, text: str) -> Sensor:
    """A camera config's text (or a camera artefact's) → the sensor it describes."""
    data = load_data(path, text)
    if isinstance(data, dict) and data.get("kind") == "heikkila/camera":
        return sensor_from_config(data.get("camera"), path, "camera")
    if isinstance(data, dict):
        unknown = [k for k in data if k not in CAMERA_CONFIG_KEYS]
        if unknown:
            raise InputError(f"unknown key {unknown[0]!r} (allowed: {', '.join(CAMERA_CONFIG_KEYS)})", path)
    return sensor_from_config(data, path)


def check_intrinsics(vec, sensor: Sensor, path: str | None, names: Iterable[str] | None = None,
                     where: str = "intrinsics") -> None:
    """Physically sane intrinsics (exit 2 naming the parameter): f within 1 µm … 100 m,
    s_u within 0.1 … 10, the principal point within ten image sizes of the image (an estimate
    outside the image but nearer is what an ill-posed problem gives: calibrate writes it and
    flags it ill-determined, so every later step must read it), and the
    distortion terms moving a point at the sensor's corner by less than 10 times its
    radius (|k1|·R², |k2|·R⁴, |k3|·R⁶ < 10, |p|·R < 10; R = half the sensor diagonal)."""
    from heikkila_cli.model.camera import IDX

    v = np.asarray(vec, float)
    check = set(PARAM_NAMES) if names is None else set(names)
    R = 0.5 * float(np.hypot(*sensor.sensor_size_mm))
    w, h = sensor.image_size
    limits = {
        "f": (FOCAL_MM[0], FOCAL_MM[1]),
        "s_u": (0.1, 10.0),
        "u0": (-10.0 * w, 11.0 * w),
        "v0": (-10.0 * h, 11.0 * h),
        "k1": (-10.0 / R**2, 10.0 / R**2),
        "k2": (-10.0 / R**4, 10.0 / R**4),
        "k3": (-10.0 / R**6, 10.0 / R**6),
        "p1": (-10.0 / R, 10.0 / R),
        "p2": (-10.0 / R, 10.0 / R),
    }
    for n in PARAM_NAMES:
        if n not in check:
            continue
        x = float(v[IDX[n]])
        lo, hi = limits[n]
        if not (math.isfinite(x) and lo <= x <= hi):
            key = artefact_key(n)
            label = f"{where}.{key}" if where else key
            msg = f"{label}: {x:g} is outside the physically sane range {lo:.3g} … {hi:.3g}"
            if n.startswith(("k", "p")):
                msg += f" for a sensor {sensor.sensor_size_mm[0]:g} × {sensor.sensor_size_mm[1]:g} mm"
            raise InputError(msg, path)


# ---------------------------------------------------------------------------- observations


@dataclass
class View:
    """One image's (or point table's) observations.

    Arrays are aligned: ``ids`` (N,), ``object`` (N, 3) mm, ``image`` (N, 2) px,
    ``normal`` (N, 3) unit vectors or None. ``extra`` holds per-point detection
    measurements (name → (N,) or (N, k) arrays) that are carried along unchanged.
    """

    name: str
    ids: np.ndarray
    object: np.ndarray
    image: np.ndarray
    normal: np.ndarray | None = None
    source: dict | None = None
    status: str = "ok"
    reason: str | None = None
    extra: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(len(self.ids))

    @property
    def ok(self) -> bool:
        return self.status == "ok" and self.n > 0


@dataclass
class Observations:
    sensor: Sensor
    target: dict
    views: list[View]
    inputs: list[dict] = field(default_factory=list)
    info: dict = field(default_factory=dict)

    @property
    def good_views(self) -> list[View]:
        return [v for v in self.views if v.ok]

    @property
    def dot_radius_mm(self) -> float | None:
        r = self.target.get("dot_radius_mm") if isinstance(self.target, dict) else None
        return None if r is None else float(r)


def failed_view(name: str, reason: str, source: dict | None = None) -> View:
    return View(
        name=name,
        ids=np.zeros(0, dtype=int),
        object=np.zeros((0, 3)),
        image=np.zeros((0, 2)),
        normal=None,
        source=source,
        status="failed",
        reason=reason,
    )


def observations_to_dict(obs: Observations) -> dict:
    """The observations artefact; each view's points as columns (one array per field)."""
    out = header("heikkila/observations", obs.inputs)
    out["camera"] = sensor_to_config(obs.sensor)
    out["target"] = obs.target
    if obs.info:
        out["info"] = obs.info
    views = []
    for v in obs.views:
        vd: dict[str, Any] = {"name": v.name}
        if v.source is not None:
            vd["source"] = v.source
        vd["status"] = v.status
        if v.reason:
            vd["reason"] = v.reason
        if v.info:
            vd["info"] = v.info
        cols: dict[str, Any] = {
            "id": np.asarray(v.ids, dtype=np.int64).reshape(-1),
            "object": np.asarray(v.object, dtype=float).reshape(-1, 3),
            "image": np.asarray(v.image, dtype=float).reshape(-1, 2),
        }
        if v.normal is not None:
            cols["normal"] = np.asarray(v.normal, dtype=float).reshape(-1, 3)
        cols.update(v.extra)
        vd["points"] = cols
        views.append(vd)
    out["views"] = views
    return out


_POINT_KEYS = {"id", "object", "image", "normal"}
MAX_ID = 2**53


def point_records(points) -> list[dict]:
    """Per-point mappings from an artefact's ``points`` in either layout: a list of
    per-point mappings (schema 1), or columns (schema 2) — a mapping of equal-length lists,
    or a list of them whose other entries (such as ``view``) hold for all their points."""
    out: list[dict] = []
    for block in [points] if isinstance(points, dict) else (points or []):
        if not isinstance(block.get("id"), list):
            out.append(block)
            continue
        cols = {k: c for k, c in block.items() if isinstance(c, list)}
        common = {k: c for k, c in block.items() if k not in cols}
        out.extend({**common, **dict(zip(cols, row))} for row in zip(*cols.values()))
    return out


def observations_from_dict(data: dict, path: str, bools: bool = True) -> Observations:
    """``bools``: whether the text may hold booleans (JSON without ``true``/``false`` cannot),
    which a list of numbers must not contain; without, columns are checked as arrays."""
    c = Checker(path)
    sensor = sensor_from_config(c.get(data, "camera", "", dict), path, "camera")
    target = c.get(data, "target", "", dict, required=False, default={})
    if "dot_radius_mm" in target and target["dot_radius_mm"] is not None:
        c.number(target["dot_radius_mm"], "target.dot_radius_mm", positive=True)
    raw_views = c.get(data, "views", "", list)
    views = []
    names = set()
    for vi, rv in enumerate(raw_views):
        where = f"views[{vi}]"
        if not isinstance(rv, dict):
            c.fail(where, "expected a mapping")
        name = c.get(rv, "name", where, str, required=False, default=f"view{vi:03d}")
        if name in names:
            c.fail(f"{where}.name", f"duplicate view name {name!r}")
        names.add(name)
        status = c.get(rv, "status", where, str, required=False, default="ok")
        if status not in ("ok", "failed"):
            c.fail(f"{where}.status", f"expected 'ok' or 'failed', got {status!r}")
        pts = c.get(rv, "points", where, (list, dict), required=False, default=[])
        columns = _point_columns(c, pts, f"{where}.points", bools) if isinstance(pts, dict) else (
            _point_rows(c, pts, where))
        ids, obj, img, normals, extra = columns
        sorted_ids = np.sort(ids)
        same = sorted_ids[1:] == sorted_ids[:-1]
        if same.any():
            c.fail(f"{where}.points", f"duplicate point id {int(sorted_ids[int(np.argmax(same))])}")
        views.append(
            View(
                name=name,
                ids=ids,
                object=obj,
                image=img,
                normal=normals,
                source=rv.get("source"),
                status=status,
                reason=rv.get("reason"),
                extra=extra,
                info=c.get(rv, "info", where, dict, required=False, default={}),
            )
        )
    info = c.get(data, "info", "", dict, required=False, default={})
    return Observations(sensor, target, views, inputs=data.get("inputs") or [], info=info)


def _number_column(c: Checker, values, key: str, n: int, width: int = 0, bools: bool = True) -> np.ndarray:
    """``n`` numbers (``width`` 0) or ``n`` rows of ``width`` numbers → a float array,
    checked as :meth:`Checker.number` checks one number (which names the first bad one)."""
    if not isinstance(values, list) or len(values) != n:
        c.fail(key, f"expected {n} {'numbers' if width == 0 else f'rows of {width} numbers'}")
    if not bools:  # only ints and floats make a numeric array of the right shape
        try:
            a = np.array(values)
        except ValueError:
            a = None
        if a is not None and a.dtype.kind in "if" and a.shape == ((n,) if width == 0 else (n, width)):
            a = a.astype(float)
            rows = a.reshape(n, max(width, 1))
            if np.isfinite(rows).all() and not (np.abs(rows) > 1e12).any():
                return a
    flat = values
    if width:
        if n and (set(map(type, values)) != {list} or set(map(len, values)) != {width}):
            i = next(i for i, r in enumerate(values) if not isinstance(r, list) or len(r) != width)
            c.fail(key, f"expected {width} numbers (row {i})")
        flat = list(chain.from_iterable(values))
    if not set(map(type, flat)) <= {int, float}:
        for i, x in enumerate(flat):
            c.number(x, f"{key}[{i // max(width, 1)}]")
    a = np.array(flat, dtype=float).reshape((n,) if width == 0 else (n, width))
    rows = a.reshape(n, max(width, 1))
    bad = np.flatnonzero(~np.isfinite(rows).all(axis=1) | (np.abs(rows) > 1e12).any(axis=1))
    for x in rows[bad[0]] if bad.size else ():
        c.number(float(x), f"{key}[{bad[0]}]")
    return a


def _point_columns(c: Checker, pts: dict, where: str, bools: bool = True):
    """Schema 2: a view's points as columns (arrays already parsed by
    :func:`load_observations` when they are plain, else lists)."""
    if any(isinstance(v, _Column) for v in pts.values()):
        found = _parsed_point_columns(pts)
        if found is not None:
            return found
        pts = {k: (v.tolist() if isinstance(v, _Column) else v) for k, v in pts.items()}
    has_points = any(isinstance(pts.get(k), list) and pts[k] for k in ("object", "image"))
    raw_ids = c.get(pts, "id", where, list, required=has_points, default=[])
    if not set(map(type, raw_ids)) <= {int}:
        k = next(k for k, i in enumerate(raw_ids) if isinstance(i, bool) or not isinstance(i, int))
        c.fail(f"{where}.id[{k}]", f"expected an integer, got {type(raw_ids[k]).__name__}")
    n = len(raw_ids)
    if n and max(map(abs, raw_ids)) > 2**53:
        k = next(k for k, i in enumerate(raw_ids) if abs(i) > 2**53)
        c.fail(f"{where}.id[{k}]", f"out of range (|id| ≤ 2^53), got {raw_ids[k]}")
    ids = np.array(raw_ids, dtype=np.int64).reshape(n)
    obj = _number_column(c, c.get(pts, "object", where, list, required=n > 0, default=[]), f"{where}.object", n, 3,
                         bools)
    img = _number_column(c, c.get(pts, "image", where, list, required=n > 0, default=[]), f"{where}.image", n, 2,
                         bools)
    normals = None
    if pts.get("normal") is not None:
        normals = _number_column(c, pts["normal"], f"{where}.normal", n, 3, bools)
        norm = np.linalg.norm(normals, axis=1)
        if np.any(norm < 1e-9):
            c.fail(f"{where}.normal[{int(np.argmax(norm < 1e-9))}]", "zero vector")
        normals = _unit(normals)
    extra = {}
    for k, vals in pts.items():
        if k in _POINT_KEYS:
            continue
        if not isinstance(vals, list) or len(vals) != n:
            c.fail(f"{where}.{k}", f"expected a list of {n} values")
        extra[k] = _extra_array(vals)
    return ids, obj, img, normals, extra


class _Column:
    """A numeric array of an artefact's JSON text, parsed at C speed
    (:func:`_json_with_columns`): ``values`` (N,) or (N, k) floats, ``exact_int`` whether
    every number is an integer literal below 2⁵³, ``plain`` whether every value is finite
    and at most 1e12 in magnitude (:meth:`Checker.number`'s test), ``text`` the JSON text."""

    __slots__ = ("values", "exact_int", "plain", "_raw", "_span")

    def __init__(self, values: np.ndarray, exact_int: bool, plain: bool, raw: bytes, span: tuple[int, int]):
        self.values, self.exact_int, self.plain, self._raw, self._span = values, exact_int, plain, raw, span

    @property
    def text(self) -> str:
        return self._raw[self._span[0]:self._span[1]].decode("ascii")

    def tolist(self) -> list:
        """The array as the JSON parser gives it (ints and floats as written)."""
        return json.loads(self.text)


def _parsed_point_columns(pts: dict):
    """:func:`_point_columns` of parsed arrays that need no element checks, else None (the
    caller checks the lists and names what is wrong)."""
    if not set(pts) <= _POINT_KEYS or not all(isinstance(pts.get(k), _Column) for k in ("id", "object", "image")):
        return None
    ids, obj, img, nrm = (pts.get(k) for k in ("id", "object", "image", "normal"))
    n = len(ids.values)
    if not (ids.exact_int and ids.values.ndim == 1 and obj.values.shape == (n, 3) and img.values.shape == (n, 2)):
        return None
    if nrm is not None and not (isinstance(nrm, _Column) and nrm.values.shape == (n, 3)):
        return None
    if not (obj.plain and img.plain and (nrm is None or nrm.plain)):
        return None
    normals = None
    if nrm is not None:
        norm = np.sqrt(np.sum(nrm.values * nrm.values, axis=1))
        if (norm < 1e-9).any():
            return None
        normals = nrm.values / norm[:, None]
    return ids.values.astype(np.int64), obj.values, img.values, normals, {}


COLUMN_MIN_NUMBERS = 16  # shorter arrays are left to the JSON parser
TOKEN_TABLE_ROWS = 1 << 20  # numbers whose spans are found at a time (16 MB), doubled for a longer array


def _json_with_columns(text: str, path: str, raw: bytes | None = None):
    """The artefact's JSON with its long numeric arrays (one level, or rows of one width)
    parsed by a compiled scan instead of one Python object per number: views' point
    columns become :class:`_Column`, every other such array the list the JSON parser
    gives. None when this does not apply or the text is not valid JSON (the caller
    parses it the ordinary way, which names the error). Duplicate keys and constants
    are refused as :func:`load_data` does. ``raw``: the text's UTF-8 bytes when the caller
    has them (no second copy is made)."""
    from heikkila_cli._textkernels import ARRAY, numeric_arrays_from, parse_floats

    if "\\u0000" in text:  # the placeholders below could be confused with the file's strings
        return None
    if raw is None:
        raw = text.encode("utf-8")
    buf = np.frombuffer(raw, dtype=np.uint8)
    # room for every number the text could hold (one byte and a comma each): only the
    # pages written are memory; the token spans, 16 bytes a number, are taken a table of
    # TOKEN_TABLE_ROWS at a time, parsed into ``values`` and the table reused
    most = len(raw) // 2 + 1
    values, exact, is_int = np.empty(most), np.empty(most, dtype=np.bool_), np.empty(most, dtype=np.bool_)
    arrays = np.empty((len(raw) // (2 * COLUMN_MIN_NUMBERS) + 1, 6), dtype=np.int64)
    rows = TOKEN_TABLE_ROWS
    tokens = np.empty((min(rows, most), 2), dtype=np.int64)
    resume = np.zeros(1, dtype=np.int64)
    n_arr = n_tok = start = 0
    while True:
        got = numeric_arrays_from(buf, COLUMN_MIN_NUMBERS, arrays[n_arr:], tokens, is_int[n_tok:], start, resume)
        if got == -1:  # Arrays.TABLES_FULL
            return None
        found = got if got >= 0 else -2 - got
        if found:
            used = int(arrays[n_arr + found - 1, ARRAY["first"]] + arrays[n_arr + found - 1, ARRAY["used"]])
            parse_floats(buf, tokens[:used], values[n_tok:n_tok + used], exact[n_tok:n_tok + used])
            for k in np.flatnonzero(~exact[n_tok:n_tok + used]).tolist():
                values[n_tok + k] = float(raw[tokens[k, 0]:tokens[k, 1]])
            arrays[n_arr:n_arr + found, ARRAY["first"]] += n_tok
            n_arr, n_tok = n_arr + found, n_tok + used
        if got >= 0:
            break
        if not found and int(resume[0]) == start:  # one array larger than the table
            rows *= 2
            tokens = np.empty((min(rows, most), 2), dtype=np.int64)
        start = int(resume[0])
    del tokens
    if n_arr <= 0:
        return None
    arrays = arrays[:n_arr]
    values, exact, is_int = values[:n_tok], exact[:n_tok], is_int[:n_tok]
    first = arrays[:, ARRAY["first"]]
    exact_int = np.logical_and.reduceat(is_int & exact, first)
    plain = np.logical_and.reduceat(np.abs(values) <= 1e12, first)  # False for NaN and ±inf
    del exact, is_int
    pieces, prev = [], 0
    for a, (start, end, _, _, _, _) in enumerate(arrays.tolist()):
        pieces.append(raw[prev:start])
        pieces.append(b'"\\u0000%d"' % a)
        prev = end
    pieces.append(raw[prev:])
    try:
        data = json.loads(b"".join(pieces).decode("utf-8"), parse_constant=_reject_constant,
                          object_pairs_hook=_no_duplicate_keys)
    except (ValueError, RecursionError):
        return None
    bounds = arrays.tolist()

    def column(ref: str) -> _Column:
        a = int(ref[1:])
        start, end, rows, width, first, used = bounds[a]
        v = values[first:first + used]
        return _Column(v.reshape(rows, width) if rows else v, bool(exact_int[a]), bool(plain[a]), raw, (start, end))

    def restore(obj):
        if isinstance(obj, dict):
            return {k: restore(v) for k, v in obj.items()}
        if isinstance(obj, list):
            return [restore(v) for v in obj]
        if isinstance(obj, str) and obj[:1] == "\x00":
            return column(obj).tolist()
        return obj

    if not isinstance(data, dict):
        return restore(data)
    out = {}
    for key, value in data.items():
        if key != "views" or not isinstance(value, list):
            out[key] = restore(value)
            continue
        views = []
        for rv in value:
            if isinstance(rv, dict) and isinstance(rv.get("points"), dict):
                rv = {k: (v if k == "points" else restore(v)) for k, v in rv.items()}
                rv["points"] = {k: (column(v) if k in _POINT_KEYS and isinstance(v, str) and v[:1] == "\x00"
                                    else restore(v)) for k, v in rv["points"].items()}
                views.append(rv)
            else:
                views.append(restore(rv))
        out[key] = views
    return out


def _extra_array(vals: list) -> np.ndarray:
    try:
        return np.array([np.nan if x is None else x for x in vals], dtype=float)
    except (TypeError, ValueError):
        return np.array(vals, dtype=object)


def _point_rows(c: Checker, pts: list, where: str):
    """Schema 1: a view's points as a list of per-point mappings."""
    n = len(pts)
    ids = np.zeros(n, dtype=np.int64)
    obj = np.zeros((n, 3))
    img = np.zeros((n, 2))
    normals = np.zeros((n, 3))
    have_normal = None
    extra_keys: list[str] = []
    extra_vals: dict[str, list] = {}
    for pi, p in enumerate(pts):
        pw = f"{where}.points[{pi}]"
        if not isinstance(p, dict):
            c.fail(pw, "expected a mapping")
        ids[pi] = c.get(p, "id", pw, int)
        obj[pi] = c.vector(c.get(p, "object", pw), f"{pw}.object", 3)
        img[pi] = c.vector(c.get(p, "image", pw), f"{pw}.image", 2)
        hn = p.get("normal") is not None
        if have_normal is None:
            have_normal = hn
        elif have_normal != hn:
            c.fail(f"{pw}.normal", "some points of this view have normals and some do not")
        if hn:
            normals[pi] = c.vector(p["normal"], f"{pw}.normal", 3)
            if float(np.linalg.norm(normals[pi])) < 1e-9:
                c.fail(f"{pw}.normal", "zero vector")
        if pi == 0:
            extra_keys = [k for k in p if k not in _POINT_KEYS]
            extra_vals = {k: [] for k in extra_keys}
        for k in extra_keys:
            extra_vals[k].append(p.get(k))
    extra = {k: _extra_array(vals) for k, vals in extra_vals.items()}
    return ids, obj, img, _unit(normals) if have_normal else None, extra


def _unit(normals: np.ndarray) -> np.ndarray:
    return normals / np.sqrt(np.sum(normals * normals, axis=1))[:, None]


def load_observations(path: str) -> Observations:
    return observations_from_text(str(path), read_text(path))


def observations_from_text(path: str, text: str, raw: bytes | None = None) -> Observations:
    """The observations artefact of a file's text (``raw``: its UTF-8 bytes, when at hand)."""
    data = None if is_yaml_path(path) else _json_with_columns(text, str(path), raw)
    data = read_artefact(path, "heikkila/observations", text, data)
    bools = is_yaml_path(path) or "true" in text or "false" in text
    return observations_from_dict(data, str(path), bools)


def intrinsics_from_dict(d: dict, path: str, where: str = "intrinsics") -> np.ndarray:
    """Intrinsic vector (``PARAM_NAMES`` order) from an artefact's ``intrinsics`` mapping.

    The artefact key for f is ``f_mm``; k3 may be absent (0).
    """
    c = Checker(path)
    if not isinstance(d, dict):
        c.fail(where, "expected a mapping")
    vec = np.zeros(len(PARAM_NAMES))
    for i, name in enumerate(PARAM_NAMES):
        key = artefact_key(name)
        if key not in d or d[key] is None:
            if name == "k3":
                continue
            c.fail(f"{where}.{key}", "missing")
        vec[i] = c.number(d[key], f"{where}.{key}", positive=name in ("f", "s_u"))
    return vec


def intrinsics_to_dict(vec) -> dict:
    return {artefact_key(n): float(vec[i]) for i, n in enumerate(PARAM_NAMES)}


# ---------------------------------------------------------------------------- camera


@dataclass
class CameraArtefact:
    """What a camera artefact carries, in the numerical core's terms.

    ``params``: intrinsic vector (``PARAM_NAMES``); ``poses``: view name → (rvec, t);
    ``raw``: the whole artefact mapping as read (for the keys not modelled here).
    """

    sensor: Sensor
    params: np.ndarray
    poses: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    std: dict[str, float | None] = field(default_factory=dict)
    steps: list[str] = field(default_factory=list)
    raw: dict = field(default_factory=dict)


def load_camera(path: str) -> CameraArtefact:
    """Read a camera artefact (``kind: heikkila/camera``)."""
    return camera_from_text(str(path), read_text(path))


def camera_from_text(path: str, text: str) -> CameraArtefact:
    data = read_artefact(path, "heikkila/camera", text)
    return camera_from_dict(data, path)


def camera_from_dict(data: dict, path: str) -> CameraArtefact:
    c = Checker(path)
    sensor = sensor_from_config(c.get(data, "camera", "", dict), path, "camera")
    params = intrinsics_from_dict(c.get(data, "intrinsics", "", dict), path)
    poses = {}
    for i, e in enumerate(c.get(data, "extrinsics", "", list, required=False, default=[])):
        where = f"extrinsics[{i}]"
        name = c.get(e, "view", where, str)
        rvec = c.vector(c.get(e, "rvec", where), f"{where}.rvec", 3)
        t = c.vector(c.get(e, "position", where), f"{where}.position", 3)
        poses[name] = (rvec, t)
    check_intrinsics(params, sensor, path)
    std = data.get("std") or {}
    steps = data.get("steps") or []
    return CameraArtefact(sensor, params, poses, std, list(steps), data)


def camera_to_dict(
    sensor: Sensor,
    params,
    *,
    std=None,
    poses: list[tuple[str, np.ndarray, np.ndarray]] | None = None,
    pose_std: list[np.ndarray] | None = None,
    fixed: Iterable[str] = (),
    steps: Iterable[str] = (),
    inputs: Iterable[dict] = (),
    **sections,
) -> dict:
    """A camera artefact mapping (``kind: heikkila/camera``).

    ``params``: intrinsic vector; ``std``: (9,) one-sigma values (NaN or None for fixed
    parameters); ``poses``: [(view name, rvec, t)]; ``pose_std``: per view (6,) σ of
    (rvec, t) or None. Extra keyword sections (``residuals``, ``solver``, ``bias`` …) are
    written as given, after the standard keys.
    """
    from heikkila_cli.model.rotation import eulers_from_matrices, matrices_from_rvecs

    out = header("heikkila/camera", inputs)
    out["camera"] = sensor_to_config(sensor)
    out["steps"] = list(steps)
    out["intrinsics"] = intrinsics_to_dict(params)
    if std is not None:
        out["std"] = {k: (None if v is None or not np.isfinite(v) else float(v))
                      for k, v in intrinsics_to_dict(std).items()}
    out["fixed"] = [artefact_key(n) for n in PARAM_NAMES if n in set(fixed)]
    ext = []
    poses = list(poses or [])
    if poses:  # all views at once
        W = np.array([np.asarray(r, float).reshape(3) for _, r, _ in poses])
        T = np.array([np.asarray(t, float).reshape(3) for _, _, t in poses])
        R = matrices_from_rvecs(W)
        angles = np.degrees(eulers_from_matrices(R))
        centres = -np.einsum("vji,vj->vi", R, T)
    for i, (name, _, _) in enumerate(poses):
        e = {
            "view": name,
            "position": T[i],
            "angles_deg": angles[i],
            "rvec": W[i],
            "camera_centre_mm": centres[i],
        }
        if pose_std is not None and pose_std[i] is not None:
            e["std"] = {"rvec": pose_std[i][:3], "position": pose_std[i][3:]}
        ext.append(e)
    out["extrinsics"] = ext
    out.update(sections)
    return out
