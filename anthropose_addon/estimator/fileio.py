"""Reading JSON with limits, strict JSON out, atomic writes.

Used by the CLI, the add-on and the harness (it is in the estimator floor so
all three can import it): a file the user made is never left cut or empty,
and a bad input file is an :class:`~.errors.InputError`, never a traceback.

- :func:`atomic_write_text` / :func:`atomic_write_bytes`: a temporary file in
  the target's folder, fsync, then :func:`os.replace`.  A kill at any moment
  leaves either the old file or the complete new one.  A symlink at the
  target is replaced by the new file, not followed (the link's target is
  left alone).
- :func:`check_writable`: the checks that make a write fail, done before the
  work (a directory, a missing folder, a read-only folder).
- :func:`loads_json` / :func:`read_json`: UTF-8 (a BOM is accepted), at most
  :data:`MAX_JSON_BYTES`, nesting at most :data:`MAX_JSON_DEPTH`, integers of
  at most :data:`MAX_INT_DIGITS` digits.
- :func:`dumps_strict`: ``json.dumps(..., allow_nan=False)`` with a message
  naming the first non-finite number.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

from .errors import AnthroposeError, InputError

__all__ = ["MAX_JSON_BYTES", "MAX_JSON_DEPTH", "MAX_INT_DIGITS", "atomic_write_text", "atomic_write_bytes",
           "check_writable", "loads_json", "read_json", "dumps_strict", "first_non_finite"]

#: Largest JSON input read (bytes): an observation is about 1 kB, a batch of 10,000 about 10 MB.
#: Parsed JSON takes ~20 times its size in memory (a 26 MB file of 2.1 M keys: 510 MB peak).
MAX_JSON_BYTES = 16_000_000
#: Deepest nesting of arrays/objects accepted: the formats need 4 (a batch, an observation, landmarks, a point).
MAX_JSON_DEPTH = 32
#: Longest integer literal accepted: a float holds at most ~1.8e308 (309 digits).
MAX_INT_DIGITS = 309


# --- writing ----------------------------------------------------------------------
def check_writable(path) -> Path:
    """Raise :class:`~.errors.AnthroposeError` if ``path`` cannot be written; returns it as a Path.

    Checked: the path is not a directory, its folder exists and is a folder, and the folder accepts new
    files (a temporary file is created and removed: permissions alone do not tell, e.g. for root or a
    read-only mount).
    """
    p = Path(path)
    if p.is_dir():
        raise AnthroposeError(f"output {str(p)!r} is a folder: give a file name, e.g. {str(p / 'estimate.json')!r}")
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.exists():
        raise AnthroposeError(f"output folder {str(folder)!r} does not exist: create it first or choose another path")
    if not folder.is_dir():
        raise AnthroposeError(f"output path {str(p)!r}: {str(folder)!r} is not a folder")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".check", dir=folder)
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise AnthroposeError(f"cannot write into folder {str(folder)!r} ({e.strerror or e}): "
                              "choose a folder you can write to") from None
    return p


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, fsync, rename).

    Raises
    ------
    OSError
        When the folder cannot take the file (the target is then unchanged and no temporary is left).
    """
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if p.exists() and not p.is_symlink():
            try:  # keep the permissions of the file being replaced
                os.chmod(tmp, p.stat().st_mode & 0o7777)
            except OSError:
                pass
        else:
            os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, p)  # replaces a symlink itself, never its target
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:  # make the rename itself durable
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass  # not every platform can fsync a folder (Windows)


def atomic_write_text(path, text: str) -> None:
    """:func:`atomic_write_bytes` of ``text`` encoded as UTF-8."""
    atomic_write_bytes(path, text.encode("utf-8"))


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


# --- reading ----------------------------------------------------------------------
def _parse_int(s: str):
    if len(s.lstrip("-")) > MAX_INT_DIGITS:
        raise InputError(f"an integer of {len(s.lstrip('-'))} digits is too large for a number "
                         f"(at most {MAX_INT_DIGITS} digits): give coordinates in pixels")
    return int(s)


def _depth(obj) -> int:
    """Nesting depth of arrays/objects, without recursion."""
    best, stack = 0, [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, (list, dict)):
            best = max(best, d)
            if d > MAX_JSON_DEPTH:
                return d
            stack.extend((v, d + 1) for v in (o.values() if isinstance(o, dict) else o))
    return best


def loads_json(data, source: str = "the input", max_bytes: int = MAX_JSON_BYTES):
    """Parse JSON text or bytes with the limits of this module.

    Raises
    ------
    InputError
        Not UTF-8, too large, not JSON, nested too deep, an integer too long.
    """
    if isinstance(data, (bytes, bytearray)):
        if len(data) > max_bytes:
            raise InputError(f"{source} is {len(data) / 1e6:.1f} MB, more than the {max_bytes / 1e6:.0f} MB "
                             "an observation file may have: split a batch into smaller files")
        try:
            text = bytes(data).decode("utf-8-sig")
        except UnicodeDecodeError as e:
            raise InputError(f"{source} is not UTF-8 text (byte {e.start}: {bytes(data[e.start:e.start + 1])!r}): "
                             "save it as UTF-8") from None
    else:
        text = data[1:] if data.startswith("\ufeff") else data
        if len(text) > max_bytes:
            raise InputError(f"{source} holds {len(text)} characters, more than {max_bytes}: split it")
    try:
        obj = json.loads(text, parse_int=_parse_int)
    except RecursionError:
        raise InputError(f"{source} is nested too deep (more than {MAX_JSON_DEPTH} levels of arrays/objects)") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{source} is not valid JSON: {e}") from None
    except InputError as e:
        raise InputError(f"{source}: {e}") from None
    except ValueError as e:  # e.g. Python's own limit on integer digits
        raise InputError(f"{source} cannot be read as JSON: {e}") from None
    if _depth(obj) > MAX_JSON_DEPTH:
        raise InputError(f"{source} is nested too deep (more than {MAX_JSON_DEPTH} levels of arrays/objects)")
    return obj


def read_json(path, max_bytes: int = MAX_JSON_BYTES):
    """Read and parse a JSON file with the limits of :func:`loads_json` (the size is checked before reading)."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if p.is_dir():
            raise InputError(f"{str(p)!r} is a folder, not a JSON file")
        if size > max_bytes:
            raise InputError(f"{str(p)!r} is {size / 1e6:.1f} MB, more than the {max_bytes / 1e6:.0f} MB "
                             "an observation file may have: split it into smaller files")
        with open(p, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as e:
        raise InputError(f"cannot read {str(p)!r}: {e.strerror or e}") from None
    return loads_json(data, repr(str(p)), max_bytes)


# --- strict JSON out -------------------------------------------------------------
def first_non_finite(obj, path: str = "$"):
    """JSON path of the first NaN/infinite float in ``obj`` (dicts, lists, tuples), or None."""
    try:  # the common case, everything finite, at the C encoder's speed (the walk below took 1-2 ms a drag)
        json.dumps(obj, allow_nan=False)
        return None
    except (TypeError, ValueError):
        pass
    stack = [(obj, path)]
    while stack:
        o, p = stack.pop()
        if isinstance(o, float):
            if not math.isfinite(o):
                return p
        elif isinstance(o, dict):
            stack.extend((v, f"{p}.{k}") for k, v in reversed(list(o.items())))
        elif isinstance(o, (list, tuple)):
            stack.extend((v, f"{p}[{i}]") for i, v in reversed(list(enumerate(o))))
    return None


def dumps_strict(obj, **kw) -> str:
    """``json.dumps`` that refuses NaN and infinity (they are not JSON), naming where one is."""
    try:
        return json.dumps(obj, allow_nan=False, **kw)
    except ValueError:
        where = first_non_finite(obj)
        raise AnthroposeError(f"cannot write a non-finite number at {where} as JSON; please report it") from None
