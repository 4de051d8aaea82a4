"""The trajectory-reader registry: every registered format reads back a file the test wrote.

Each format has a writer here, independent of the reader's code, that writes a chosen pelvis
path; the registered reader must give that path back. A format registered without a writer here
fails :func:`test_every_registered_reader_has_a_round_trip_writer`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from test_trajectories import OPENSIM_NAMES, waist_markers_world, write_c3d, write_csv, write_trc
from test_trajectory_rigs import RIGS, pelvis_path, write_bvh

from mrba_tune.data.trajectories import (
    _READERS,
    TRAJECTORY_EXTENSIONS,
    TRAJECTORY_READERS,
    load_trajectory,
)
from mrba_tune.errors import TrajectoryFormatError

RATE_HZ = 100.0


def _truth(time_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x, y, heading, _height, _roll = pelvis_path(time_s)
    return x, y, heading


def _write_csv(path: Path) -> Path:
    time_s = np.arange(301) / RATE_HZ
    return write_csv(path, time_s, *_truth(time_s))


def _write_c3d(path: Path) -> Path:
    time_s = np.arange(301) / RATE_HZ
    markers = waist_markers_world(*_truth(time_s))
    return write_c3d(path, RATE_HZ, markers, ("L_IAS", "R_IAS", "L_IPS", "R_IPS"))


def _write_trc(path: Path) -> Path:
    time_s = np.arange(301) / RATE_HZ
    return write_trc(path, time_s, waist_markers_world(*_truth(time_s)), OPENSIM_NAMES)


def _write_bvh(path: Path) -> Path:
    return write_bvh(path, RIGS["translating-root-z-up-m-120hz"], duration_s=3.0)


#: Format name -> (writer of a file of the known path, tolerance of the read-back path [m, rad]).
WRITERS: dict[str, tuple[Callable[[Path], Path], float]] = {
    "csv": (_write_csv, 1e-12),
    "c3d": (_write_c3d, 1e-5),  # C3D stores float32 millimetres
    "trc": (_write_trc, 1e-5),
    "bvh": (_write_bvh, 2e-4),
}


def test_every_registered_reader_has_a_round_trip_writer() -> None:
    assert {reader.name for reader in _READERS} == set(WRITERS)


def test_the_registry_maps_every_extension_to_one_reader() -> None:
    assert tuple(TRAJECTORY_READERS) == TRAJECTORY_EXTENSIONS
    assert set(TRAJECTORY_EXTENSIONS) == {".csv", ".c3d", ".trc", ".bvh"}
    for extension, reader in TRAJECTORY_READERS.items():
        assert extension == extension.lower() and extension.startswith(".")
        assert extension in reader.extensions and reader.description
    with pytest.raises(TypeError):
        TRAJECTORY_READERS[".xyz"] = _READERS[0]  # type: ignore[index]


@pytest.mark.parametrize("reader", _READERS, ids=lambda r: r.name)
def test_each_reader_reads_back_the_path_the_test_wrote(tmp_path: Path, reader) -> None:
    write, tolerance = WRITERS[reader.name]
    path = write(tmp_path / f"walk{reader.extensions[0]}")
    loaded = load_trajectory(path, sample_rate_hz=RATE_HZ, smoothing_hz=0.0)
    assert loaded.source == str(path)
    x, y, heading = _truth(loaded.time_s)
    np.testing.assert_allclose(loaded.x_m, x, atol=tolerance)
    np.testing.assert_allclose(loaded.y_m, y, atol=tolerance)
    np.testing.assert_allclose(loaded.heading_rad, heading, atol=tolerance)


def test_an_unregistered_extension_lists_the_registered_ones(tmp_path: Path) -> None:
    path = tmp_path / "walk.mot"
    path.write_text("nothing")
    with pytest.raises(TrajectoryFormatError, match=r"'\.mot'; use one of \['\.bvh', '\.c3d'"):
        load_trajectory(path)


def test_the_study_accepts_exactly_the_registered_extensions() -> None:
    from mrba_tune.study import pipeline

    assert pipeline._TRAJECTORY_SUFFIXES == TRAJECTORY_EXTENSIONS
