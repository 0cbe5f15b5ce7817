"""Files written whole or not at all (rsv_drake.atomic_files)."""

import pytest

from rsv_drake.atomic_files import replaced_on_success, write_bytes_atomic, write_text_atomic


def test_write_replaces_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "sub" / "record.json"
    write_text_atomic(p, "old\n")
    write_bytes_atomic(p, b"new\n", fsync=True)
    assert p.read_bytes() == b"new\n"
    assert [q.name for q in p.parent.iterdir()] == ["record.json"]


def test_failed_write_keeps_the_old_file(tmp_path):
    p = tmp_path / "labels.nrrd"
    p.write_text("the user's data")
    with pytest.raises(RuntimeError), replaced_on_success(p, suffix=".nrrd") as tmp:
        assert tmp.name.endswith(".part.nrrd") and tmp.parent == tmp_path
        tmp.write_text("half")
        raise RuntimeError("writer died")
    assert p.read_text() == "the user's data"
    assert [q.name for q in tmp_path.iterdir()] == ["labels.nrrd"]


def test_concurrent_writers_get_distinct_temporaries(tmp_path):
    p = tmp_path / "mesh.obj"
    with replaced_on_success(p) as a, replaced_on_success(p) as b:
        assert a != b
        a.write_text("a")
        b.write_text("b")
    assert p.read_text() == "a"  # the outer context renames last
