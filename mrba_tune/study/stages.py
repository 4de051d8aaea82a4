"""Content-addressed pipeline stages: rerun a stage only when its inputs or settings changed.

Each stage has a key: the SHA-256 of its name, the toolkit version, its settings (canonical JSON)
and the SHA-256 of every input file, upstream outputs included. After a stage finishes, a record
``<state_dir>/<stage>.json`` stores the key, the id of the run that computed it, the hash of
every input and output, and for each input an earlier stage wrote, that stage and its run
(``from``). A later run reuses the stage when the key matches and every output still exists with
the recorded hash. Outputs are written atomically by the stages themselves and the record is
written last, so a run interrupted mid-stage recomputes exactly that stage on resume and never
trusts a half-written file.

A stage's outputs are bound to the run that wrote them: an input that an earlier stage of this
run wrote must still have the hash that stage recorded, and no input may change while a stage
computes; otherwise another process is writing into the folder and the stage is refused
(:class:`~mrba_tune.errors.ConfigError`) rather than recording someone else's file as its own.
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
from mrba_tune.errors import ConfigError
from mrba_tune.fileio import read_json, sha256_file, sha256_text, write_json_atomic


@dataclass(frozen=True)
class StageOutcome:
    """What happened to one stage in one run."""

    name: str
    key: str
    reused: bool
    seconds: float
    outputs: tuple[str, ...]
    run_id: str = ""  # the run that computed the outputs (an earlier one when reused)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "key": self.key,
            "reused": self.reused,
            "seconds": self.seconds,
            "outputs": list(self.outputs),
            "run_id": self.run_id,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> StageOutcome:
        return cls(
            str(data["name"]),
            str(data["key"]),
            bool(data["reused"]),
            float(data["seconds"]),
            tuple(str(p) for p in data["outputs"]),
            str(data.get("run_id", "")),
        )


def stage_key(
    name: str,
    settings: Any,
    inputs: Sequence[str | os.PathLike[str]],
    hashes: Sequence[str] | None = None,
) -> str:
    """The cache key of a stage: name, toolkit version, settings and input file contents.

    ``hashes`` are the inputs' SHA-256 when already computed (same order as ``inputs``).
    """
    payload = {
        "stage": name,
        "version": __version__,
        "settings": settings,
        "inputs": sorted(hashes if hashes is not None else [sha256_file(p) for p in inputs]),
    }
    return sha256_text(json.dumps(payload, sort_keys=True, default=str))


class StageRunner:
    """Runs stages in order, reusing those whose key and outputs are unchanged.

    ``run_id`` names this run in the records it writes (a fresh one is made if not given).
    """

    def __init__(self, state_dir: str | os.PathLike[str], run_id: str | None = None) -> None:
        self.state_dir = Path(state_dir)
        self.run_id = run_id or f"{int(time.time())}-{os.getpid()}-{os.urandom(3).hex()}"
        self.outcomes: list[StageOutcome] = []
        # Output (relative name) -> (stage, run id, sha256) of the stages run so far.
        self._written: dict[str, tuple[str, str, str]] = {}

    def _record_path(self, name: str) -> Path:
        return self.state_dir / f"{name}.json"

    def _record(self, name: str) -> dict[str, Any] | None:
        record_path = self._record_path(name)
        if not record_path.exists():
            return None
        try:
            record = read_json(record_path)
        except ConfigError:
            return None
        return record if isinstance(record, dict) else None

    def _reusable(self, record: dict[str, Any] | None, key: str, outputs: Sequence[Path]) -> bool:
        if record is None or record.get("key") != key:
            return False
        hashes = record.get("outputs", {})
        if not isinstance(hashes, dict):
            return False
        for path in outputs:
            if not path.exists() or hashes.get(self._name(path)) != sha256_file(path):
                return False
        return True

    def _name(self, path: Path) -> str:
        # Relative to the folder that holds the records, so a copied or moved folder is reused.
        return os.path.relpath(path, self.state_dir.parent)

    def _check_bound(self, name: str, inputs: Sequence[Path], hashes: Sequence[str]) -> None:
        """Refuse an input an earlier stage of this run wrote that has changed since."""
        for path, digest in zip(inputs, hashes, strict=True):
            written = self._written.get(self._name(path))
            if written is not None and written[2] != digest:
                raise ConfigError(
                    f"{path}: changed after stage '{written[0]}' of run {written[1]} wrote it and "
                    f"before stage '{name}' read it; another process is writing into this "
                    "folder: stop it and rerun"
                )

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
        input_paths = [Path(p) for p in inputs]
        input_hashes = [sha256_file(p) for p in input_paths]
        self._check_bound(name, input_paths, input_hashes)
        key = stage_key(name, settings, input_paths, input_hashes)
        start = time.perf_counter()
        record = self._record(name)
        reused = self._reusable(record, key, output_paths)
        if reused:
            assert record is not None
            run_id = str(record.get("run_id", ""))
            output_hashes = {k: str(v) for k, v in record["outputs"].items()}
        else:
            run_id = self.run_id
            self._record_path(name).unlink(missing_ok=True)
            compute()
            missing = [str(p) for p in output_paths if not p.exists()]
            if missing:
                raise RuntimeError(f"stage '{name}' did not write {missing}")
            for path, digest in zip(input_paths, input_hashes, strict=True):
                if sha256_file(path) != digest:
                    raise ConfigError(
                        f"{path}: changed while stage '{name}' was computing; another process "
                        "is writing into this folder: stop it and rerun"
                    )
            output_hashes = {self._name(p): sha256_file(p) for p in output_paths}
            upstream = {
                self._name(p): {
                    "stage": self._written[self._name(p)][0],
                    "run_id": self._written[self._name(p)][1],
                }
                for p in input_paths
                if self._name(p) in self._written
            }
            write_json_atomic(
                self._record_path(name),
                {
                    "key": key,
                    "run_id": run_id,
                    "inputs": {
                        self._name(p): d for p, d in zip(input_paths, input_hashes, strict=True)
                    },
                    "from": upstream,
                    "outputs": output_hashes,
                },
            )
        for path in output_paths:
            self._written[self._name(path)] = (name, run_id, output_hashes[self._name(path)])
        outcome = StageOutcome(
            name,
            key,
            reused,
            time.perf_counter() - start,
            tuple(str(p) for p in output_paths),
            run_id,
        )
        self.outcomes.append(outcome)
        return outcome
