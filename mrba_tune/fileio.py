"""Small file helpers shared by every stage: atomic writes, hashing and strict YAML/JSON I/O."""

from __future__ import annotations

import contextlib
import errno
import functools
import hashlib
import json
import os
import re
import secrets
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from mrba_tune.errors import ConfigError, MrbaTuneError

# Size caps applied before parsing, so a huge file is refused at once instead of after minutes
# and gigabytes. Configuration, study, model and gain files are 1-3 kB; 256 kB leaves a wide
# margin and bounds the pure-Python YAML parse of the largest accepted file to about a second.
MAX_YAML_BYTES = 256 << 10
MAX_JSON_BYTES = 64 << 20

# Temporary files of atomic writes: ``.<name>.<random>.tmp`` next to the target. A run killed
# while writing leaves one behind; :func:`remove_stale_temporaries` clears them.
TEMPORARY_SUFFIX = ".tmp"
# This version's names, and those of the mkstemp-based writer before it.
_TEMPORARY_NAME = re.compile(r"^\..+\.([0-9a-f]{12}|[a-z0-9_]{8})\.tmp$")


def _create_temporary(target: Path) -> tuple[int, str]:
    """Create ``.<name>.<random>.tmp`` next to ``target`` with the mode a plain open() gives.

    The file is created with ``os.open(..., 0o666)`` so the kernel applies the process umask
    (and any default ACL) itself, exactly as for ``open(path, "w")``: the umask is never read,
    so there is no ``os.umask`` set-and-restore race between threads, and no dependence on
    ``/proc``. ``tempfile.mkstemp`` would force 0600 and need the umask to undo it.
    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    flags |= getattr(os, "O_BINARY", 0)
    for _ in range(100):
        name = target.parent / f".{target.name}.{secrets.token_hex(6)}{TEMPORARY_SUFFIX}"
        try:
            return os.open(name, flags, 0o666), str(name)
        except FileExistsError:
            continue
    raise FileExistsError(f"{target}: could not create a temporary file next to it")


def _fsync_directory(directory: Path) -> None:
    """Make a rename in ``directory`` durable (a no-op where directories cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:  # e.g. Windows, where a directory cannot be opened for fsync
        return
    try:
        os.fsync(fd)
    except OSError as error:
        # Some file systems do not support fsync on a directory; the rename itself is done.
        if error.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


_STORAGE_ERRORS = tuple(
    getattr(errno, name) for name in ("ENOSPC", "EDQUOT", "EIO", "EFBIG") if hasattr(errno, name)
)


def _write_error(target: Path, error: OSError) -> MrbaTuneError:
    """A one-line error for a failed write: a path problem is bad input (3), the rest exit 1."""
    reason = error.strerror or type(error).__name__
    if isinstance(error, (NotADirectoryError, IsADirectoryError, PermissionError)) or (
        error.errno in (errno.EROFS, errno.ENOENT, errno.ENAMETOOLONG, errno.EEXIST)
    ):
        return ConfigError(f"{target}: cannot write here ({reason}); choose a writable file path")
    return MrbaTuneError(f"{target}: writing failed ({reason}); nothing was replaced")


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path`` and rename it onto ``path`` only on success.

    An interrupted or failing writer never leaves a half-written ``path`` behind. The data is
    fsync'ed before the rename and the directory after it, so a power cut leaves either the old
    or the new file. A new file gets the permissions ``open(path, "w")`` would give it (0666
    less the umask); a replaced file keeps its permission bits.
    """
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = _create_temporary(target)
    except OSError as error:
        raise _write_error(target, error) from None
    encoding = None if "b" in mode else "utf-8"
    try:
        with contextlib.suppress(FileNotFoundError):
            os.chmod(fd, stat.S_IMODE(os.stat(target).st_mode))
        with open(fd, mode, encoding=encoding) as handle:
            try:
                yield handle
            except OSError as error:
                # A full disk shows up in the writer's own write() calls.
                if error.errno in _STORAGE_ERRORS:
                    raise _write_error(target, error) from None
                raise
            try:
                handle.flush()
                os.fsync(handle.fileno())
            except OSError as error:
                raise _write_error(target, error) from None
        try:
            os.replace(tmp_name, target)
            _fsync_directory(target.parent)
        except OSError as error:
            raise _write_error(target, error) from None
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp_name)
        raise


def remove_stale_temporaries(folder: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporary files of atomic writes that a killed run left in ``folder``.

    Only call this while holding the folder's lock: a live writer's temporary file looks the
    same. Returns the files removed.
    """
    removed = []
    for candidate in sorted(Path(folder).glob(f".*{TEMPORARY_SUFFIX}")):
        if _TEMPORARY_NAME.match(candidate.name) and candidate.is_file():
            with contextlib.suppress(FileNotFoundError):
                candidate.unlink()
                removed.append(candidate)
    return removed


def check_output_path(path: str | os.PathLike[str], kind: str = "file", flag: str = "") -> Path:
    """Check, before any work, that ``path`` can be written as a ``kind`` (``file``/``folder``).

    Refused (:class:`ConfigError`, exit code 3, one line naming the path): a file path that is a
    folder or a device, a folder path that is a file, a path below a file, and a location where
    no file can be created. The last is probed by creating and removing a temporary file in the
    nearest existing folder: permission bits alone do not tell (root ignores them, and
    read-only or virtual file systems refuse anyway). Nothing else is created.
    """
    target = Path(path)
    label = f"{flag} " if flag else ""
    if kind not in ("file", "folder"):
        raise ValueError(f"kind must be 'file' or 'folder', not {kind!r}")
    if kind == "file" and target.is_dir():
        raise ConfigError(
            f"{target}: {label}is a folder, but a file is expected here; give a file path "
            "(a file inside that folder, for example)"
        )
    if kind == "file" and target.exists() and not target.is_file():
        raise ConfigError(
            f"{target}: {label}exists and is not a regular file (a device or pipe); "
            "mrba-tune writes files atomically and would replace it: give a file path"
        )
    if kind == "folder" and target.exists() and not target.is_dir():
        raise ConfigError(
            f"{target}: {label}is a file, but a folder is expected here; give a folder path"
        )
    ancestor = target if kind == "folder" else target.parent
    while not ancestor.exists():
        if ancestor.parent == ancestor:
            break
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ConfigError(
            f"{target}: {label}cannot be created: {ancestor} is a file, not a folder; "
            "choose another path"
        )
    try:
        fd, probe = _create_temporary(ancestor / ".mrba-tune-write-check")
    except OSError as error:
        raise ConfigError(
            f"{target}: {label}is not writable ({ancestor}: {error.strerror or error}); "
            "choose a folder you can write to"
        ) from None
    os.close(fd)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(probe)
    return target


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    with atomic_open(path, "w") as handle:
        handle.write(text)


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as handle:
        handle.write(data)


def write_json_atomic(path: str | os.PathLike[str], payload: Any) -> None:
    """Write ``payload`` as indented, key-sorted JSON atomically; NaN/inf are refused."""
    write_text_atomic(path, json.dumps(payload, indent=2, sort_keys=True, allow_nan=False) + "\n")


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def sha256_text(text: str) -> str:
    """Hex SHA-256 of a UTF-8 string."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _read_capped(target: Path, limit: int, what: str) -> bytes:
    """The bytes of ``target``, refused before reading when larger than ``limit``."""
    try:
        with open(target, "rb") as handle:
            data = handle.read(limit + 1)
            size = max(os.fstat(handle.fileno()).st_size, len(data))
    except FileNotFoundError:
        raise ConfigError(f"{target}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{target}: is a directory, expected a {what} file") from None
    except OSError as error:
        raise ConfigError(f"{target}: cannot read ({error.strerror or error})") from None
    if len(data) > limit:
        raise ConfigError(
            f"{target}: {_size(size)}, over the {_size(limit)} limit for {what} files (refused "
            "before parsing); check the path, this is not such a file"
        )
    return data


def _size(size: int) -> str:
    return f"{size / (1 << 20):.3g} MB" if size >= 1 << 20 else f"{size / (1 << 10):.3g} kB"


#: The longest integer a YAML file may hold [decimal digits]. No count, delay or rate in these
#: files needs more than a few; Python itself refuses to convert more than 4300 digits, and the
#: conversion of a long one is quadratic in its length.
MAX_YAML_INTEGER_DIGITS = 30

# YAML 1.2 core-schema floats with an exponent and no '.', or no exponent sign ('8.0e1', '1e6',
# '2.5E3'): PyYAML resolves YAML 1.1, where these are strings. Read as numbers here, so a value
# a YAML 1.2 writer emits means what it says ('.5', '1.0e+3' and '1.5' already are floats).
_YAML12_FLOAT = r"^[-+]?(?:\.[0-9]+|[0-9][0-9_]*(?:\.[0-9_]*)?)[eE][-+]?[0-9]+$"


@functools.lru_cache(maxsize=1)
def strict_safe_loader() -> Any:
    """The ``yaml.SafeLoader`` subclass every toolkit file is read with (built on first use).

    Two changes to PyYAML's safe loader: YAML 1.2 exponent floats (``8.0e1``, ``1e6``) are
    numbers, not strings; and an integer of more than :data:`MAX_YAML_INTEGER_DIGITS` digits is
    refused (a ``yaml.constructor.ConstructorError``, reported as invalid YAML) before Python
    converts it.
    """
    import re

    import yaml

    class StrictSafeLoader(yaml.SafeLoader):
        """``yaml.SafeLoader`` with YAML 1.2 exponent floats and bounded integers."""

        def construct_yaml_int(self, node: Any) -> Any:
            digits = sum(ch.isdigit() for ch in str(node.value))
            if digits > MAX_YAML_INTEGER_DIGITS:
                raise yaml.constructor.ConstructorError(
                    None,
                    None,
                    f"an integer of {digits} digits (at most {MAX_YAML_INTEGER_DIGITS} are read)",
                    node.start_mark,
                )
            return super().construct_yaml_int(node)

    StrictSafeLoader.add_constructor("tag:yaml.org,2002:int", StrictSafeLoader.construct_yaml_int)
    StrictSafeLoader.add_implicit_resolver(
        "tag:yaml.org,2002:float", re.compile(_YAML12_FLOAT), list("-+0123456789.")
    )
    return StrictSafeLoader


def _yaml_loader(text: str) -> Any:
    # The pure-Python loader, not libyaml's CSafeLoader: the two disagree on corner cases (tabs
    # before a colon), and the gain-file reader re-scans with the pure-Python parser.
    return strict_safe_loader()(text)


def _check_nodes(loader: Any, root: Any, target: Path) -> None:
    """Refuse aliases and duplicated mapping keys anywhere in a composed YAML document.

    PyYAML keeps the last of duplicated keys without a word, so ``K:`` written twice in a gain
    file would silently pick one. The walk is iterative: nesting depth cannot overflow it.
    """
    import yaml

    seen: set[int] = set()
    stack: list[tuple[Any, str]] = [(root, "")]
    while stack:
        node, where = stack.pop()
        if id(node) in seen:  # a composed node reached twice is an alias
            line = node.start_mark.line + 1
            raise ConfigError(
                f"{target}: YAML aliases/anchors are not allowed (line {line}); write values out"
            )
        seen.add(id(node))
        if isinstance(node, yaml.SequenceNode):
            stack.extend((item, f"{where}[{i}]") for i, item in enumerate(node.value))
        elif isinstance(node, yaml.MappingNode):
            first: dict[Any, int] = {}
            for key_node, value_node in node.value:
                name = key_node.value if isinstance(key_node, yaml.ScalarNode) else None
                path = f"{where}.{name}" if where else str(name)
                if name is not None:
                    # Compare keys as the loaded dict would: 1, 01 and true are one key.
                    key = loader.construct_object(key_node)
                    try:
                        hash(key)
                    except TypeError:
                        continue
                    line = key_node.start_mark.line + 1
                    if key in first:
                        raise ConfigError(
                            f"{target}: duplicated key '{path}' at line {line} (first at line "
                            f"{first[key]}); a key may appear once, remove one of them"
                        )
                    first[key] = line
                stack.append((key_node, path))
                stack.append((value_node, path))


def read_yaml(path: str | os.PathLike[str], max_bytes: int = MAX_YAML_BYTES) -> Any:
    """Read a YAML file strictly; any problem is a one-line :class:`ConfigError`.

    Refused: files over ``max_bytes`` (before parsing), tags that would construct Python objects,
    aliases (anchors: a configuration or gain file has no use for them), duplicated mapping keys
    at any depth (named with their line), and text that is not UTF-8.
    """
    import yaml

    target = Path(path)
    data = _read_capped(target, max_bytes, "YAML")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ConfigError(
            f"{target}: not UTF-8 text (byte {error.start}); save it as UTF-8"
        ) from None
    loader = None
    try:
        loader = _yaml_loader(text)  # checks the characters already
        node = loader.get_single_node()
        if node is None:
            return None
        _check_nodes(loader, node, target)
        return loader.construct_document(node)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        raise ConfigError(f"{target}: invalid YAML{where}: {problem}") from None
    except RecursionError:
        raise ConfigError(f"{target}: invalid YAML: nested too deeply") from None
    finally:
        if loader is not None:
            loader.dispose()


def read_json(path: str | os.PathLike[str]) -> Any:
    """Read a JSON file; any problem is a one-line :class:`ConfigError`."""
    target = Path(path)
    data = _read_capped(target, MAX_JSON_BYTES, "JSON")
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ConfigError(f"{target}: cannot read JSON ({error})") from None
    except RecursionError:
        raise ConfigError(f"{target}: cannot read JSON (nested too deeply)") from None


def dump_yaml(payload: Any) -> str:
    """Serialise ``payload`` as block-style YAML with keys in insertion order."""
    import yaml

    class _Dumper(yaml.SafeDumper):
        def ignore_aliases(self, data: Any) -> bool:  # never emit anchors
            return True

    return yaml.dump(payload, Dumper=_Dumper, sort_keys=False, default_flow_style=False)
