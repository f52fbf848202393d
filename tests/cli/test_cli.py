import json

import pytest

from tests.conftest import assert_clean_user_error


def test_backends_lists_every_profile_with_availability(cli):
    r = cli("backends", "--json", env={"QISKIT_IBM_TOKEN": ""})
    assert r.code == 0, r.stderr
    rows = {row["name"]: row for row in json.loads(r.stdout)}
    for name in ("aer-statevector", "aer-noisy", "torch-lif", "nengo-cpu", "loihi-emu"):
        assert rows[name]["available"], rows[name]
    assert not rows["loihi"]["available"] and "NxSDK" in rows["loihi"]["reason"]
    ibm = rows["ibm-runtime"]
    assert ibm["kind"] == "quantum"
    assert ibm["available"] or "account" in ibm["reason"].lower()


def test_backends_table_is_readable(cli):
    r = cli("backends")
    assert r.code == 0 and "aer-noisy" in r.stdout and "loihi-emu" in r.stdout


def test_show_config_prints_resolved_toml_with_flags(cli):
    r = cli("show-config", "--preset", "paper", "--quantum", "aer-statevector", "--seed", "4")
    assert r.code == 0, r.stderr
    assert 'backend = "aer-statevector"' in r.stdout and "seed = 4" in r.stdout
    assert "n_agents = 10" in r.stdout


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("show-config", "--preset", "huge"), "unknown preset"),
        (("show-config", "--config", "/nonexistent.toml"), "does not exist"),
        (("show-config", "--seed", "-1"), "--seed"),
        (("show-config", "--bogus"), "no such option"),
        (("nosuchcommand",), "no such command"),
        (("run", "--episodes", "0"), "--episodes"),
        (("evidence", "--seeds", "0"), "--seeds"),
        (("evidence", "--eval-episodes", "0"), "--eval-episodes"),
        (("evidence", "--preset", "huge", "--out", "/nonexistent/e"), "unknown preset"),
    ],
)
def test_bad_input_exits_2_with_one_line(cli, args, needle):
    assert_clean_user_error(cli(*args), needle)


def test_malformed_config_file(cli, tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[train\nepisodes = 3")
    assert_clean_user_error(cli("show-config", "--config", str(f)), "malformed TOML")
    f.write_text("[train]\nepisodez = 3\n")
    assert_clean_user_error(cli("show-config", "--config", str(f)), "episodez")


def test_help_lists_every_command(cli):
    r = cli("--help")
    assert r.code == 0
    for command in (
        "backends",
        "run",
        "train",
        "evaluate",
        "resume",
        "calibrate",
        "export",
        "port",
        "compare",
        "report",
    ):
        assert command in r.stdout


# --out of the wrong kind: an existing folder where a file goes, an existing file where a folder
# goes, or a file in the way of the path. Each is refused before any work, nothing is written.
_OUT_CASES = [
    (("calibrate", "--quantum", "aer-noisy", "--job", "readout"), "adir", "is a folder"),
    (("calibrate", "--quantum", "aer-noisy", "--job", "readout", "--force"), "adir", "folder"),
    (("calibrate", "--quantum", "aer-noisy", "--job", "readout"), "afile/r.json", "is a file"),
    (("export", "--run", "norun"), "afile/bundle", "afile is a file"),
    (("export", "--run", "norun"), "afile", "is a file, not a folder"),
    (("compare", "--algos", "vdn", "--seeds", "1"), "afile", "is a file, not a folder"),
    (("run", "--preset", "demo", "--episodes", "1"), "afile", "is a file, not a folder"),
    (("train", "--preset", "demo", "--episodes", "1"), "afile/run", "afile is a file"),
    (("evidence", "--seeds", "1"), "afile", "is a file, not a folder"),
]


@pytest.mark.parametrize(("args", "out", "needle"), _OUT_CASES)
def test_out_of_the_wrong_kind_exits_2_before_any_work(cli, tmp_path, args, out, needle):
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("mine\n")
    r = cli(*args, "--out", out, cwd=tmp_path)
    assert_clean_user_error(r, needle, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir", "afile"]
    assert not any((tmp_path / "adir").iterdir()) and (tmp_path / "afile").read_text() == "mine\n"


def test_train_takes_comma_separated_ablations_into_the_run_config(cli, tmp_path):
    """(``robustness --ablate`` is repeatable; ``run``/``train --ablate`` stay one comma list.)"""
    import tomllib

    from tests.runs.conftest import write_tiny

    cfg = write_tiny(tmp_path / "tiny.toml", episodes=1)
    out = tmp_path / "run"
    r = cli("train", "--config", str(cfg), "--ablate", "fusion,guard", "--out", str(out))
    assert r.code == 0, r.stderr[-2000:]
    safety = tomllib.loads((out / "config.toml").read_text())["safety"]
    assert safety["fusion"] is False and safety["spiking_guard"] is False
