"""The provenance section every report carries: what made it, from which files, with which tools.

A reader of a report must be able to tell that it describes exactly the files they deploy. The
section lists the toolkit and dependency versions, the command line (or the study file) that
made the report, and the SHA-256 of every input and of the model and gain files it describes.
For a gain file it also repeats the file's own checksum and recorded creation time.

Determinism: the section holds nothing that changes between two runs on the same inputs. It
never reads the clock; the only times shown are those recorded inside the input files (a gain
file's ``provenance.created_utc``).

Stage report builders and CLIs call :func:`add_provenance`::

    add_provenance(report, command=command_line(), inputs={"motor model": "model.yaml",
                                                           "validation log": ["a.csv", "b.csv"]},
                   base="reports/paper")

Paths are shown relative to ``base`` (the report's folder), never as absolute paths: the table
shows the first :data:`SHORT_HASH_CHARS` characters of each SHA-256 (the full hash in the cell's
tooltip), and a block in ``sha256sum`` format under it lists the full hashes, so
``sha256sum -c`` run in the report's folder checks every input.
"""

from __future__ import annotations

import os
import platform
import shlex
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Union

from mrba_tune.errors import ConfigError

if TYPE_CHECKING:
    from mrba_tune.report.document import Report

PathLike = Union[str, "os.PathLike[str]"]
#: Distributions whose versions the provenance lists (import names are not needed: no import).
DEPENDENCIES = (
    "numpy",
    "scipy",
    "pandas",
    "pyarrow",
    "casadi",
    "control",
    "matplotlib",
    "PyYAML",
    "ezc3d",
    "Jinja2",
)
#: Keys of an input's YAML/JSON content that are repeated in the provenance table.
_RECORDED_KEYS = ("schema", "structure", "controller", "checksum")
_RECORDED_PROVENANCE_KEYS = ("created_utc", "model_sha256", "gains_sha256", "gains_checksum")
_YAML_SUFFIXES = (".yaml", ".yml")
#: Characters of a SHA-256 shown in a table (the full hash is in the tooltip and the check block).
SHORT_HASH_CHARS = 12


def display_path(path: PathLike, base: PathLike | None = None) -> str:
    """``path`` as a report shows it: relative to ``base`` (default: the working folder).

    POSIX separators; a path on another drive (no relative form) is shown by its name.
    """
    import posixpath

    target = Path(path)
    if not target.is_absolute() and base is None:
        return target.as_posix()
    try:
        relative = os.path.relpath(target.resolve(), Path(base or ".").resolve())
    except ValueError:
        return target.name
    return posixpath.join(*Path(relative).parts) if relative != "." else "."


def display_name(path: PathLike, base: PathLike | None = None) -> str:
    """A short name for a heading or caption: :func:`display_path` inside ``base``, else the
    file name (the provenance table gives the full relative path)."""
    shown = display_path(path, base)
    return Path(path).name if shown.startswith("..") else shown


def short_hash(digest: str) -> str:
    """The first :data:`SHORT_HASH_CHARS` hex digits of a SHA-256 (``sha256:`` kept) and "…"."""
    prefix = "sha256:" if digest.startswith("sha256:") else ""
    bare = digest.removeprefix("sha256:")
    if len(bare) <= SHORT_HASH_CHARS:
        return digest
    return f"{prefix}{bare[:SHORT_HASH_CHARS]}\u2026"


@dataclass(frozen=True)
class InputRecord:
    """One input file of a report.

    Attributes
    ----------
    role : str
        What the file is to the report (``"motor model"``, ``"gain file"``, ``"drive log"``).
    path : str
        The path as given (not resolved, so the report does not depend on the working folder).
    sha256 : str
        Hex SHA-256 of the file's bytes.
    size_bytes : int
    recorded : tuple of (key, value)
        Facts the file records about itself (schema, gain checksum, recorded creation time).
    """

    role: str
    path: str
    sha256: str
    size_bytes: int
    recorded: tuple[tuple[str, str], ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {
            "role": self.role,
            "path": self.path,
            "sha256": self.sha256,
            "size_bytes": self.size_bytes,
            "recorded": dict(self.recorded),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> InputRecord:
        return cls(
            str(data["role"]),
            str(data["path"]),
            str(data["sha256"]),
            int(data["size_bytes"]),
            tuple((str(k), str(v)) for k, v in dict(data.get("recorded", {})).items()),
        )


@dataclass(frozen=True)
class Provenance:
    """Everything the provenance section of a report shows."""

    toolkit_version: str
    python_version: str
    dependencies: tuple[tuple[str, str], ...]
    command: str
    study: str | None
    inputs: tuple[InputRecord, ...]
    notes: tuple[str, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict[str, Any]:
        return {
            "toolkit_version": self.toolkit_version,
            "python_version": self.python_version,
            "dependencies": dict(self.dependencies),
            "command": self.command,
            "study": self.study,
            "inputs": [record.to_dict() for record in self.inputs],
            "notes": list(self.notes),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Provenance:
        return cls(
            str(data["toolkit_version"]),
            str(data["python_version"]),
            tuple((str(k), str(v)) for k, v in dict(data["dependencies"]).items()),
            str(data["command"]),
            None if data.get("study") is None else str(data["study"]),
            tuple(InputRecord.from_dict(r) for r in data["inputs"]),
            tuple(str(n) for n in data.get("notes", [])),
        )

    def sha256_of(self, role: str) -> list[str]:
        """SHA-256 of every input with ``role``, in the order given."""
        return [record.sha256 for record in self.inputs if record.role == role]


def command_line(argv: Sequence[str] | None = None) -> str:
    """The ``mrba-tune ...`` command line of this process (or of ``argv``), shell-quoted.

    ``argv`` is the argument list after the program name, as the CLI's ``main`` receives it.
    """
    arguments = list(sys.argv[1:] if argv is None else argv)
    return shlex.join(["mrba-tune", *arguments])


def dependency_versions() -> tuple[tuple[str, str], ...]:
    """(distribution, version) of every dependency in :data:`DEPENDENCIES`, without importing."""
    from importlib.metadata import PackageNotFoundError, version

    out = []
    for name in DEPENDENCIES:
        try:
            out.append((name, version(name)))
        except PackageNotFoundError:
            out.append((name, "not installed"))
    return tuple(out)


def _recorded_facts(path: Path) -> tuple[tuple[str, str], ...]:
    """Self-description of a toolkit file (schema, checksum, recorded time); () for others."""
    import json

    suffix = path.suffix.lower()
    if suffix not in (*_YAML_SUFFIXES, ".json"):
        return ()
    try:
        text = path.read_text(encoding="utf-8")
        if suffix == ".json":
            content = json.loads(text)
        else:
            import yaml

            content = yaml.safe_load(text)
    except (OSError, UnicodeDecodeError, ValueError, ImportError):
        return ()
    except Exception:  # a YAML error: the stage that reads the file reports it properly
        return ()
    if not isinstance(content, dict):
        return ()
    facts = [(k, str(content[k])) for k in _RECORDED_KEYS if isinstance(content.get(k), str)]
    recorded = content.get("provenance")
    if isinstance(recorded, dict):
        facts += [
            (f"provenance.{k}", str(recorded[k]))
            for k in _RECORDED_PROVENANCE_KEYS
            if isinstance(recorded.get(k), str)
        ]
    return tuple(facts)


def input_record(role: str, path: PathLike) -> InputRecord:
    """Hash one input file; a missing or unreadable file is a :class:`ConfigError`."""
    from mrba_tune.fileio import sha256_file

    target = Path(path)
    try:
        digest = sha256_file(target)
        size = target.stat().st_size
    except FileNotFoundError:
        raise ConfigError(
            f"{target}: {role} not found; a report describes existing files only"
        ) from None
    except OSError as error:
        raise ConfigError(f"{target}: cannot read the {role} ({error})") from None
    return InputRecord(role, str(path), digest, int(size), _recorded_facts(target))


def collect_provenance(
    command: str | Sequence[str] | None = None,
    inputs: Mapping[str, PathLike | Sequence[PathLike]] | None = None,
    study: PathLike | None = None,
    notes: Sequence[str] = (),
) -> Provenance:
    """Gather the provenance of a report.

    Parameters
    ----------
    command : str or sequence of str, optional
        The command line that made the report (see :func:`command_line`); a sequence is
        shell-quoted. ``None`` records ``"(library call)"``: the clock and ``sys.argv`` are not
        read, so a library caller gets a deterministic section.
    inputs : mapping role -> path or sequence of paths
        Every file the report reads or describes; each is hashed (SHA-256).
    study : path, optional
        The study file; hashed too, listed first with role ``"study file"``.
    notes : sequence of str
        Further lines (e.g. a consistency check that could not be made).

    Raises
    ------
    ConfigError
        An input file is missing or unreadable.
    """
    from mrba_tune import __version__

    if command is None:
        command_text = "(library call)"
    elif isinstance(command, str):
        command_text = command
    else:
        command_text = shlex.join(list(command))
    records: list[InputRecord] = []
    if study is not None:
        records.append(input_record("study file", study))
    for role, value in (inputs or {}).items():
        paths = [value] if isinstance(value, (str, os.PathLike)) else list(value)
        records += [input_record(role, path) for path in paths]
    return Provenance(
        toolkit_version=__version__,
        python_version=platform.python_version(),
        dependencies=dependency_versions(),
        command=command_text,
        study=None if study is None else str(study),
        inputs=tuple(records),
        notes=tuple(notes),
    )


def _recorded_text(recorded: tuple[tuple[str, str], ...]) -> tuple[str, str]:
    """(shown, tooltip) of a file's self-recorded facts; hashes shortened in the shown text."""
    import re

    def shorten(value: str) -> str:
        return short_hash(value) if re.fullmatch(r"(sha256:)?[0-9a-f]{64}", value) else value

    shown = "; ".join(f"{k}: {shorten(v)}" for k, v in recorded)
    full = "; ".join(f"{k}: {v}" for k, v in recorded)
    return shown, (full if full != shown else "")


def add_provenance(
    report: Report,
    command: str | Sequence[str] | None = None,
    inputs: Mapping[str, PathLike | Sequence[PathLike]] | None = None,
    study: PathLike | None = None,
    notes: Sequence[str] = (),
    provenance: Provenance | None = None,
    base: PathLike | None = None,
) -> Provenance:
    """Append the provenance section to ``report`` and return what it shows.

    Give either the arguments of :func:`collect_provenance` or a ready ``provenance``.
    The section is a level-2 heading "Provenance", a paragraph with the command, a table of the
    inputs (role, path relative to ``base``, bytes, SHA-256 shortened to
    :data:`SHORT_HASH_CHARS` characters with the full hash as the cell's tooltip, self-recorded
    facts; ``table_id="provenance-inputs"``), the full hashes in ``sha256sum`` format, and a
    table of versions (``table_id="provenance-versions"``).
    """
    from mrba_tune.report.document import Cell

    if provenance is None:
        provenance = collect_provenance(command, inputs, study, notes)
    report.heading("Provenance")
    report.paragraph(f"Command: {provenance.command}")
    if provenance.study is not None:
        report.paragraph(f"Study file: {display_path(provenance.study, base)}")
    for note in provenance.notes:
        report.paragraph(note, "warn")
    rows: list[list[Any]] = []
    for record in provenance.inputs:
        shown, full = _recorded_text(record.recorded)
        rows.append(
            [
                record.role,
                display_path(record.path, base),
                str(record.size_bytes),
                Cell(short_hash(record.sha256), title=record.sha256, css_class="hash"),
                Cell(shown, title=full),
            ]
        )
    where = "the report's folder" if base is not None else "the folder the report was made in"
    report.table(
        ["role", "path", "bytes", "SHA-256", "recorded in the file"],
        rows or [["(none)", "", "", "", ""]],
        caption=f"Input files (paths relative to {where}): SHA-256 of the bytes read, its first "
        f"{SHORT_HASH_CHARS} characters here (the HTML page shows the full hash on hover); the "
        "full hashes follow.",
        table_id="provenance-inputs",
    )
    if provenance.inputs:
        report.paragraph(
            f"Full SHA-256 of every input, in sha256sum format: run 'sha256sum -c' on these "
            f"lines in {where} to check that this report describes the files you hold."
        )
        report.preformatted(
            "\n".join(
                f"{record.sha256}  {display_path(record.path, base)}"
                for record in provenance.inputs
            )
        )
    versions = [
        ["mrba-tune", provenance.toolkit_version],
        ["Python", provenance.python_version],
        *([name, value] for name, value in provenance.dependencies),
    ]
    report.table(
        ["software", "version"],
        versions,
        caption="Toolkit and dependency versions.",
        table_id="provenance-versions",
    )
    return provenance
