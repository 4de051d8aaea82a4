"""Content-addressed pipeline stages: rerun a stage only when its inputs or settings changed.

Each stage has a key: the SHA-256 of its name, the toolkit version, its settings (canonical JSON)
and the SHA-256 of every input file, upstream outputs included. After a stage finishes, a record
``<state_dir>/<stage>.json`` stores the key and the hash of every output. A later run reuses the
stage when the key matches and every output still exists with the recorded hash. Outputs are
written atomically by the stages themselves and the record is written last, so a run interrupted
mid-stage recomputes exactly that stage on resume and never trusts a half-written file.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mrba_tune import __version__
from mrba_tune.fileio import read_json, sha256_file, sha256_text, write_json_atomic


@dataclass(frozen=True)
class StageOutcome:
    """What happened to one stage in one run."""

    name: str
    key: str
    reused: bool
    seconds: float
    outputs: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "key": self.key,
            "reused": self.reused,
            "seconds": self.seconds,
            "outputs": list(self.outputs),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> StageOutcome:
        return cls(
            str(data["name"]),
            str(data["key"]),
            bool(data["reused"]),
            float(data["seconds"]),
            tuple(str(p) for p in data["outputs"]),
        )


def stage_key(name: str, settings: Any, inputs: Sequence[str | os.PathLike[str]]) -> str:
    """The cache key of a stage: name, toolkit version, settings and input file contents."""
    payload = {
        "stage": name,
        "version": __version__,
        "settings": settings,
        "inputs": sorted(sha256_file(path) for path in inputs),
    }
    return sha256_text(json.dumps(payload, sort_keys=True, default=str))


class StageRunner:
    """Runs stages in order, reusing those whose key and outputs are unchanged."""

    def __init__(self, state_dir: str | os.PathLike[str]) -> None:
        self.state_dir = Path(state_dir)
        self.outcomes: list[StageOutcome] = []

    def _record_path(self, name: str) -> Path:
        return self.state_dir / f"{name}.json"

    def _reusable(self, name: str, key: str, outputs: Sequence[Path]) -> bool:
        record_path = self._record_path(name)
        if not record_path.exists():
            return False
        try:
            record = read_json(record_path)
        except Exception:
            return False
        if record.get("key") != key:
            return False
        hashes = record.get("outputs", {})
        for path in outputs:
            if not path.exists() or hashes.get(self._name(path)) != sha256_file(path):
                return False
        return True

    def _name(self, path: Path) -> str:
        # Relative to the folder that holds the records, so a copied or moved folder is reused.
        return os.path.relpath(path, self.state_dir.parent)

    def run(
        self,
        name: str,
        settings: Any,
        inputs: Sequence[str | os.PathLike[str]],
        outputs: Sequence[str | os.PathLike[str]],
        compute: Callable[[], None],
    ) -> StageOutcome:
        """Run ``compute`` unless the stage can be reused; ``compute`` writes ``outputs``."""
        output_paths = [Path(p) for p in outputs]
        key = stage_key(name, settings, inputs)
        start = time.perf_counter()
        reused = self._reusable(name, key, output_paths)
        if not reused:
            self._record_path(name).unlink(missing_ok=True)
            compute()
            missing = [str(p) for p in output_paths if not p.exists()]
            if missing:
                raise RuntimeError(f"stage '{name}' did not write {missing}")
            write_json_atomic(
                self._record_path(name),
                {"key": key, "outputs": {self._name(p): sha256_file(p) for p in output_paths}},
            )
        outcome = StageOutcome(
            name, key, reused, time.perf_counter() - start, tuple(str(p) for p in output_paths)
        )
        self.outcomes.append(outcome)
        return outcome
