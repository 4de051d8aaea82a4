"""Atomic writes, strict YAML and the unknown-key check."""

from pathlib import Path

import pytest

from mrba_tune.errors import ConfigError, reject_unknown_keys
from mrba_tune.fileio import atomic_open, read_yaml, sha256_text, write_text_atomic


def test_atomic_write_leaves_no_file_when_the_writer_fails(tmp_path: Path) -> None:
    target = tmp_path / "out.yaml"
    with pytest.raises(RuntimeError), atomic_open(target) as handle:
        handle.write("half")
        raise RuntimeError("interrupted")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_replaces_the_old_file_only_on_success(tmp_path: Path) -> None:
    target = tmp_path / "out.txt"
    write_text_atomic(target, "old")
    with pytest.raises(RuntimeError), atomic_open(target) as handle:
        handle.write("new")
        raise RuntimeError
    assert target.read_text() == "old"


def test_read_yaml_refuses_python_tags_and_anchors(tmp_path: Path) -> None:
    tagged = tmp_path / "tag.yaml"
    tagged.write_text("a: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(ConfigError, match="tag.yaml: invalid YAML"):
        read_yaml(tagged)
    anchored = tmp_path / "anchor.yaml"
    anchored.write_text("a: &x 1\nb: *x\n")
    with pytest.raises(ConfigError, match="aliases"):
        read_yaml(anchored)


def test_read_yaml_names_a_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="nothere.yaml: file not found"):
        read_yaml(tmp_path / "nothere.yaml")


def test_unknown_key_suggests_the_closest_allowed_key() -> None:
    with pytest.raises(ConfigError, match="unknown key 'weigths'.*did you mean 'weights'"):
        reject_unknown_keys({"weigths": 1}, ["weights", "budget"], "study.yaml: tuning")
    reject_unknown_keys({"weights": 1}, ["weights"], "study.yaml")


def test_sha256_text_matches_a_known_digest() -> None:
    assert sha256_text("abc") == (
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    )
