"""Specs read and refused, stage keys, and the scheduler's rules (skip,
retry, a failure blocks only its dependants), run one stage at a time."""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import TINY, grid
from dmat_grid.spec import SpecError, load
from dmat_grid.storage import StorageError, open_storage


def write(tmp: Path, text: str) -> Path:
    p = tmp / "g.toml"
    p.write_text(text)
    return p


def test_the_tiny_spec_expands_its_matrix_and_zip(tmp_path):
    spec = load(TINY, root=tmp_path)
    names = [s.name for s in spec.stages]
    assert len(names) == 17
    assert names[0] == "selfplay" and names[-1] == "table"
    assert {"rs-ppo-s1", "rs-dmat-h1-s2", "cells-0-8", "cells-8-16"} <= set(names)
    cells = spec.stage("cells-8-16")
    assert "--range" in cells.argv and cells.argv[cells.argv.index("--range") + 1] == "8..16"
    assert set(cells.after) == {"export-ppo-s1", "export-ppo-s2", "export-dmat-h1-s1", "export-dmat-h1-s2"}
    # Every stage comes after all it needs.
    seen = set()
    for s in spec.stages:
        assert set(s.after) <= seen, s.name
        seen.add(s.name)
    assert [s.name for s in spec.needed(["rs-ppo-s2"])] == ["selfplay", "harden-ppo-s2", "rs-ppo-s2"]


def test_keys_follow_commands_and_inputs_not_the_storage_path(tmp_path):
    a = load(TINY, root=tmp_path / "a").keys()
    b = load(TINY, root=tmp_path / "b").keys()
    assert a == b
    c = load(TINY, root=tmp_path, overrides={"episodes": "24"}).keys()
    assert c["table"] != a["table"] and c["cells-0-8"] != a["cells-0-8"]
    assert c["selfplay"] == a["selfplay"]
    d = load(TINY, root=tmp_path, overrides={"selfplay_iterations": "3"}).keys()
    # A changed stage changes every stage after it, and no other.
    changed = {n for n in a if a[n] != d[n]}
    spec = load(TINY, root=tmp_path)
    assert changed == {"selfplay"} | spec.dependants("selfplay")
    # A declared input's contents are part of the key.
    p = write(tmp_path, '[grid]\nname = "x"\n[[stage]]\nname = "a"\ncommand = "true"\noutputs = "o"\ninputs = "in.txt"\n')
    k0 = load(p).keys()["a"]
    (tmp_path / "in.txt").write_text("1")
    k1 = load(p).keys()["a"]
    (tmp_path / "in.txt").write_text("2")
    assert len({k0, k1, load(p).keys()["a"]}) == 3


@pytest.mark.parametrize(
    "body, says",
    [
        ('[[stage]]\nname = "a"\ncommand = "x {nope}"\noutputs = "o"\n', "`{nope}` is not a variable"),
        ('[[stage]]\nname = "a"\ncommand = "x"\noutputs = "o"\nafter = "b"\n', "after `b` matches no stage"),
        ('[[stage]]\nname = "a"\ncommand = "x"\noutputs = "o"\n[[stage]]\nname = "a"\ncommand = "y"\noutputs = "p"\n', "used twice: a"),
        ('[[stage]]\nname = "a"\ncommand = "x"\noutputs = "o"\n[[stage]]\nname = "b"\ncommand = "y"\noutputs = "o"\n', "o is an output of both a and b"),
        ('[[stage]]\nname = "a"\ncommand = "x"\noutputs = "o"\nafter = "b"\n[[stage]]\nname = "b"\ncommand = "y"\noutputs = "p"\nafter = "a"\n', "need each other"),
        ('[[stage]]\nname = "a"\ncommand = "x"\n', "outputs must name"),
        ('[[stage]]\nname = "a"\ncommand = "x"\noutputs = "o"\ncpus = 0\n', "cpus must be a number > 0"),
        ('[[stage]]\nname = "a-{x}"\ncommand = "x"\noutputs = "o{x}"\nzip = { x = ["1", "2"], y = ["1"] }\n', "one length"),
        ('[[stage]]\nname = "a"\ncommand = "x"\noutputs = "o"\ncolour = 1\n', "unknown key(s) colour"),
        ('[[stage]]\nname = "a"\ncommand = "x \'open"\noutputs = "o"\n', "command:"),
    ],
)
def test_a_bad_spec_is_refused_naming_the_place(tmp_path, body, says):
    p = write(tmp_path, '[grid]\nname = "x"\n' + body)
    with pytest.raises(SpecError, match=None) as e:
        load(p)
    assert says in str(e.value), str(e.value)
    assert str(p) in str(e.value)


def test_cli_refusals_exit_2_and_change_nothing(tmp_path):
    p = grid("run", str(TINY), "--storage", str(tmp_path), "--set", "nope=1", "--sequential", check=False)
    assert p.returncode == 2 and "--set nope" in p.stderr
    p = grid("run", str(TINY), "--storage", "s3://bucket/x", "--sequential", check=False)
    assert p.returncode == 2 and "scheme `s3` is not supported" in p.stderr
    p = grid("run", str(tmp_path / "missing.toml"), "--sequential", check=False)
    assert p.returncode == 2 and "cannot read the spec" in p.stderr
    assert list(tmp_path.iterdir()) == [tmp_path / "missing.toml"] or not any(tmp_path.iterdir())
    with pytest.raises(StorageError):
        open_storage(tmp_path / "not-there")


FLAKY = """[grid]
name = "rules"
retries = 1
[vars]
mode = "ok"
[[stage]]
name = "first"
command = "sh -c 'echo one > first.txt'"
outputs = "first.txt"
[[stage]]
name = "bad"
after = "first"
command = "sh -c 'echo trying; test {mode} = ok && echo fixed > bad.txt'"
outputs = "bad.txt"
[[stage]]
name = "after-bad"
after = "bad"
command = "sh -c 'cat bad.txt > after.txt'"
outputs = "after.txt"
[[stage]]
name = "beside"
after = "first"
command = "sh -c 'cat first.txt > beside.txt'"
outputs = "beside.txt"
[[stage]]
name = "lazy"
command = "true"
outputs = "never.txt"
"""


def test_a_failing_stage_stops_its_dependants_only_and_says_how_to_reproduce_it(tmp_path):
    spec = write(tmp_path, FLAKY)
    store = tmp_path / "s"
    store.mkdir()
    p = grid("run", str(spec), "--storage", str(store), "--set", "mode=broken", "--sequential", "--quiet", check=False)
    assert p.returncode == 1, p.stderr
    assert "FAILED bad: exit status 1" in p.stderr
    assert "blocked after-bad" in p.stderr
    # A command that exits 0 but writes no declared output has failed too.
    assert "FAILED lazy: exited 0 but wrote no never.txt" in p.stderr
    assert "reproduce with: sh -c" in p.stderr
    assert (store / "beside.txt").read_text() == "one\n"
    assert not (store / "after.txt").exists()
    log = (store / ".grid" / "logs" / "bad.log").read_text()
    # The first attempt and one retry.
    assert log.splitlines().count("trying") == 2 and log.count("== exit 1") == 2
    st = grid("status", str(spec), "--storage", str(store), "--set", "mode=broken").stdout
    assert "bad" in st and "failed" in st and "2 done" in st, st
    # Mended, the grid goes on from where it stopped.
    p = grid("run", str(spec), "--storage", str(store), "--sequential", "--quiet", "--only", "after-bad", check=False)
    assert p.returncode == 0, p.stderr
    assert "2 ran, 1 skipped" in p.stderr, p.stderr
    assert (store / "after.txt").read_text() == "fixed\n"
    st = grid("status", str(spec), "--storage", str(store)).stdout
    assert "4 done, 1 failed" in st, st
    cmds = grid("commands", str(spec), "--storage", str(store), "--only", "after-bad").stdout
    assert cmds.splitlines()[0] == "# first" and "cat bad.txt" in cmds


def test_a_record_of_a_killed_attempt_does_not_read_as_running(tmp_path):
    spec = write(tmp_path, FLAKY)
    store = tmp_path / "s"
    (store / ".grid" / "running").mkdir(parents=True)
    # What an attempt killed with its node leaves: the record, its lock free.
    (store / ".grid" / "running" / "first.json").write_text('{"host": "gone", "pid": 1, "started": "then"}')
    (store / ".grid" / "locks").mkdir()
    (store / ".grid" / "locks" / "first.lock").write_text("")
    st = grid("status", str(spec), "--storage", str(store)).stdout
    assert "5 pending" in st, st
    # Held by a live attempt, it does.
    import fcntl
    import os

    fd = os.open(store / ".grid" / "locks" / "first.lock", os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        st = grid("status", str(spec), "--storage", str(store)).stdout
        assert "1 running" in st and "gone" in st, st
    finally:
        os.close(fd)
