# Charter: reading a file the stub's user pointed at (a scenario, a signing key) and
# checking one it will write (--truth). Whatever is wrong with it, missing, a directory, a
# FIFO, unreadable, huge, binary, not UTF-8, YAML that nests or expands without end, is one
# StubConfigError naming the file (exit 2), never a hang, a traceback or a machine out of
# memory. The companion has its own (companion/adapters/files.py): the stub imports nothing
# from it, and the two keep the same limits.
"""Careful file reading for the stub's user-supplied paths."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import yaml

from sitl_stub.errors import StubConfigError

#: a scenario larger than this is not a scenario (the companion's cap, MAX_SCENARIO_BYTES)
MAX_SCENARIO_BYTES = 4 * 1024 * 1024
#: a YAML document may expand to at most this many nodes (aliases counted every time they
#: are used): a "billion laughs" document is refused before it is built
MAX_YAML_NODES = 200_000


def _where(path, key: str) -> str:
    return f"{key} {str(path)!r}" if key != str(path) else str(path)


def read_bytes(path: str | os.PathLike, key: str, max_bytes: int) -> bytes:
    """The contents of a regular file of at most ``max_bytes``.

    Parameters
    ----------
    path : path-like
        The file.
    key : str
        What pointed at it (``config``, ``sim.signing_key_file``), for the message.
    max_bytes : int

    Raises
    ------
    StubConfigError
        Missing, not a regular file, unreadable, or too large.
    """
    p = Path(path)
    where = _where(p, key)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise StubConfigError(where, "no such file") from None
    except OSError as exc:
        raise StubConfigError(where, f"cannot read: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise StubConfigError(where, "is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):          # a FIFO or a device would block or never end
        raise StubConfigError(where, "is not a regular file")
    if st.st_size > max_bytes:
        raise StubConfigError(where, f"is {st.st_size} bytes, more than the {max_bytes} allowed")
    try:
        with p.open("rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise StubConfigError(where, f"cannot read: {exc.strerror or exc}") from None
    if len(data) > max_bytes:                 # it grew while we looked
        raise StubConfigError(where, f"is more than the {max_bytes} bytes allowed")
    return data


def read_text(path: str | os.PathLike, key: str, max_bytes: int) -> str:
    """The contents of a UTF-8 text file (see :func:`read_bytes`); binary or non-UTF-8
    content is a StubConfigError."""
    data = read_bytes(path, key, max_bytes)
    where = _where(path, key)
    if b"\0" in data:
        raise StubConfigError(where, "is a binary file, not text")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StubConfigError(where, f"is not UTF-8 text (byte 0x{data[exc.start]:02x} at "
                              f"offset {exc.start})") from None


def check_writable(path: str | os.PathLike, key: str) -> None:
    """Can a file be written at ``path`` (``--truth``)? A directory, a FIFO (opening it
    would block until someone reads it) or another non-regular file is refused."""
    p = Path(path)
    where = f"{key} {str(p)!r}"
    if p.is_dir():
        raise StubConfigError(where, "is a directory, not a file")
    if p.exists() and not p.is_file():
        raise StubConfigError(where, "is not a regular file")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise StubConfigError(where, f"its folder {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise StubConfigError(where, "cannot be written (permission denied)")


def _expanded_size(node, memo: dict, limit: int) -> int:
    """Nodes in ``node`` with every alias expanded (each shared node counted per use)."""
    key = id(node)
    if key in memo:
        return memo[key]
    memo[key] = limit + 1                     # a cycle (a recursive alias) is too big
    size = 1
    if isinstance(node, yaml.SequenceNode):
        for child in node.value:
            size += _expanded_size(child, memo, limit)
            if size > limit:
                break
    elif isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            size += _expanded_size(k, memo, limit) + _expanded_size(v, memo, limit)
            if size > limit:
                break
    memo[key] = size
    return size


#: libyaml's safe loader where PyYAML was built with it, else the pure-Python one
_SafeLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def load_yaml(text: str, where: str):
    """``yaml.safe_load`` of ``text``, refusing a document that expands past
    ``MAX_YAML_NODES`` or nests too deeply; a syntax error names its line and column."""
    loader = _SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        size = _expanded_size(node, {}, MAX_YAML_NODES)
        if size > MAX_YAML_NODES:
            raise StubConfigError(where, f"YAML expands to more than {MAX_YAML_NODES} nodes "
                                  "(aliases of aliases?); write the values out")
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise StubConfigError(where, f"not valid YAML{at}: {problem}") from None
    except RecursionError:
        raise StubConfigError(where, "YAML nested too deeply") from None
    except ValueError as exc:             # a constructor's: an integer of 5,000 digits
        raise StubConfigError(where, f"not valid YAML: {str(exc).split(';')[0]}") from None
    finally:
        loader.dispose()
