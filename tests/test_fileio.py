"""Atomic writes, strict YAML and the unknown-key check."""

import os
import re
import stat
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


# ------------------------------------------------------------------------------------------------
# Strict YAML: duplicated keys, size cap, encoding, nesting
# ------------------------------------------------------------------------------------------------


def test_read_yaml_refuses_a_duplicated_key_at_depth_naming_key_and_lines(tmp_path: Path) -> None:
    gains = tmp_path / "gains.yaml"
    gains.write_text("lqr:\n  Q: [200.0, 200.0]\n  K: [1.0, 1.0]\n  K: [14.1, 14.1]\n")
    with pytest.raises(ConfigError) as error:
        read_yaml(gains)
    assert str(error.value) == (
        f"{gains}: duplicated key 'lqr.K' at line 4 (first at line 3); a key may appear once, "
        "remove one of them"
    )


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("a: 1\nb: 2\na: 3\n", "a"),  # top level
        ("- x: 1\n  x: 2\n", "[0].x"),  # inside a list
        ("s:\n  1: a\n  01: b\n", "s.01"),  # the same integer written twice
        ("1: a\ntrue: b\n", "true"),  # 1 and true are one key of the loaded dict
        ("{a: 1, a: 2}\n", "a"),  # flow style
    ],
)
def test_read_yaml_duplicates_are_compared_as_loaded_keys(
    tmp_path: Path, text: str, key: str
) -> None:
    path = tmp_path / "dup.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=rf"duplicated key '{re.escape(key)}'"):
        read_yaml(path)


def test_read_yaml_keeps_distinct_keys_that_only_look_alike(tmp_path: Path) -> None:
    path = tmp_path / "ok.yaml"
    path.write_text("'1': text\n1: number\nk: {K: 1, k: 2}\n")
    assert read_yaml(path) == {"1": "text", 1: "number", "k": {"K": 1, "k": 2}}


def test_read_yaml_refuses_a_file_over_the_cap_before_parsing(tmp_path: Path) -> None:
    from mrba_tune.fileio import MAX_YAML_BYTES

    path = tmp_path / "huge.yaml"
    # Invalid YAML beyond the cap: the size message, not a syntax error, proves it was not parsed.
    path.write_bytes(b"a: [" + b"1, " * (MAX_YAML_BYTES // 3 + 10))
    with pytest.raises(
        ConfigError, match=r"huge\.yaml: 256 kB, over the 256 kB limit.*before parsing"
    ):
        read_yaml(path)
    exactly = tmp_path / "limit.yaml"
    exactly.write_bytes(b"a: 1\n" + b"#" * (MAX_YAML_BYTES - 6) + b"\n")
    assert read_yaml(exactly) == {"a": 1}


def test_read_yaml_peak_memory_on_a_50_mb_file_stays_near_the_cap(tmp_path: Path) -> None:
    import tracemalloc

    path = tmp_path / "gains.yaml"
    with open(path, "wb") as handle:
        handle.write(b"schema: mrba-tune/gains/1\n# ")
        handle.write(b"x" * (50 << 20))
    tracemalloc.start()
    try:
        with pytest.raises(ConfigError, match="50 MB, over the 256 kB limit"):
            read_yaml(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 4 << 20


def test_read_yaml_refuses_non_utf8_and_deep_nesting_in_one_line(tmp_path: Path) -> None:
    latin = tmp_path / "latin.yaml"
    latin.write_bytes("name: caf\xe9\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"latin\.yaml: not UTF-8 text \(byte 9\)"):
        read_yaml(latin)
    deep = tmp_path / "deep.yaml"
    deep.write_text("[" * 50_000 + "]" * 50_000)
    with pytest.raises(ConfigError, match=r"deep\.yaml: invalid YAML"):
        read_yaml(deep)


def test_read_json_has_the_same_one_line_errors(tmp_path: Path) -> None:
    from mrba_tune.fileio import read_json

    broken = tmp_path / "broken.json"
    broken.write_text('{"a": ')
    with pytest.raises(ConfigError, match=r"broken\.json: cannot read JSON"):
        read_json(broken)
    with pytest.raises(ConfigError, match=r"missing\.json: file not found"):
        read_json(tmp_path / "missing.json")
    with pytest.raises(ConfigError, match="is a directory"):
        read_json(tmp_path)


# ------------------------------------------------------------------------------------------------
# Atomic writes: permissions without the umask, fsync of file and folder, path errors
# ------------------------------------------------------------------------------------------------


def test_atomic_write_gives_a_new_file_the_umask_mode_without_calling_umask(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    previous = os.umask(0o027)
    try:

        def forbidden(mask: int) -> int:
            raise AssertionError("atomic_open must not change the process umask")

        monkeypatch.setattr(os, "umask", forbidden)
        write_text_atomic(tmp_path / "new.txt", "x")
    finally:
        monkeypatch.undo()
        os.umask(previous)
    assert stat.S_IMODE(os.stat(tmp_path / "new.txt").st_mode) == 0o640


def test_atomic_write_keeps_the_mode_of_the_file_it_replaces(tmp_path: Path) -> None:
    target = tmp_path / "secret.yaml"
    target.write_text("old")
    os.chmod(target, 0o600)
    write_text_atomic(target, "new")
    assert target.read_text() == "new"
    assert stat.S_IMODE(os.stat(target).st_mode) == 0o600


def test_atomic_write_fsyncs_the_file_then_the_folder_after_the_rename(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "model.yaml"
    synced: list[tuple[str, bool]] = []
    real_fsync = os.fsync

    def spy(fd: int) -> None:
        is_folder = stat.S_ISDIR(os.fstat(fd).st_mode)
        synced.append(("folder" if is_folder else "file", target.exists()))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", spy)
    write_text_atomic(target, "content")
    # The file before the rename (target absent), the folder after it (target present).
    assert synced == [("file", False), ("folder", True)]


def test_atomic_write_below_a_file_is_a_one_line_bad_input_error(tmp_path: Path) -> None:
    blocker = tmp_path / "report"
    blocker.write_text("a file, not a folder")
    with pytest.raises(ConfigError, match=r"report/model\.yaml: cannot write here"):
        write_text_atomic(blocker / "model.yaml", "x")


def test_remove_stale_temporaries_removes_only_atomic_write_leftovers(tmp_path: Path) -> None:
    from mrba_tune.fileio import remove_stale_temporaries

    leftovers = [tmp_path / ".gains.yaml.0123456789ab.tmp", tmp_path / ".model.yaml.k2j_x9zq.tmp"]
    keep = [tmp_path / ".notes.tmp", tmp_path / "gains.yaml", tmp_path / ".gains.yaml.XYZ.tmp"]
    for path in leftovers + keep:
        path.write_text("x")
    assert sorted(remove_stale_temporaries(tmp_path)) == sorted(leftovers)
    assert sorted(tmp_path.iterdir()) == sorted(keep)


# ------------------------------------------------------------------------------------------------
# Output paths, checked before any work
# ------------------------------------------------------------------------------------------------


def test_output_path_checks_refuse_the_wrong_kind_in_one_line(tmp_path: Path) -> None:
    from mrba_tune.fileio import check_output_path

    folder = tmp_path / "folder"
    folder.mkdir()
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    with pytest.raises(ConfigError, match=r"folder: --out is a folder, but a file is expected"):
        check_output_path(folder, "file", "--out")
    with pytest.raises(ConfigError, match=r"file\.txt: --report is a file, but a folder is exp"):
        check_output_path(a_file, "folder", "--report")
    with pytest.raises(ConfigError, match=r"cannot be created: .*file\.txt is a file, not a fold"):
        check_output_path(a_file / "sub" / "model.yaml", "file", "--out")
    with pytest.raises(ConfigError, match="not a regular file"):
        check_output_path("/dev/null", "file", "--out")
    before = sorted(tmp_path.rglob("*"))
    assert check_output_path(tmp_path / "new" / "deeper" / "model.yaml") == (
        tmp_path / "new" / "deeper" / "model.yaml"
    )
    assert sorted(tmp_path.rglob("*")) == before  # nothing created, the probe removed


@pytest.mark.skipif(not Path("/sys/kernel").is_dir(), reason="needs Linux sysfs")
def test_output_path_in_a_folder_nobody_can_write_is_refused() -> None:
    from mrba_tune.fileio import check_output_path

    # sysfs refuses new files even to root, for whom permission bits do not count.
    with pytest.raises(ConfigError, match=r"/sys/kernel/model\.yaml: --out is not writable"):
        check_output_path("/sys/kernel/model.yaml", "file", "--out")


@pytest.mark.parametrize(
    "text",
    [
        "\x00schema: x\n",  # refused by the reader when the loader is built
        "s\t\t:chema: x\n",  # libyaml accepts this, the pure-Python scanner does not
        "a: 1\n---\nb: 2\n",  # two documents
        "a: [1\n",  # unclosed flow sequence
        "? [a, b]\n: 1\n",  # unhashable key
    ],
)
def test_read_yaml_turns_every_parser_error_into_one_line(tmp_path: Path, text: str) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=r"broken\.yaml: invalid YAML") as error:
        read_yaml(path)
    assert "\n" not in str(error.value)
