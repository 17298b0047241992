"""Issue 11: every command keeps its promise. Each test reproduces one failure a new user hit
(a traceback, a late failure, a silent drop, a forged file accepted) and checks it is now one
clean ``error: <file>: <problem>`` line with exit 1, or the documented behaviour."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import time
from pathlib import Path
from typing import Any

import pytest
import torch
from _helpers_data import build_ami, build_spring

from hibridge.cli import main
from hibridge.data.io import read_dataset, validate_file
from hibridge.errors import BundleError, ConfigError
from hibridge.models.params import load_params, parse_set

#: Cap the gate's and the model's epochs: these tests check the CLI, not the training.
_PARAMS = Path(__file__).with_name("_fast_params.yaml")
FAST = ["--params", str(_PARAMS)]

# ------------------------------------------------------------------------------------------
# shared fixtures
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("sim")
    out = d / "data.csv"
    assert main(["simulate", "--conversations", "8", "--seed", "3", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory: pytest.TempPathFactory, sim_csv: Path) -> Path:
    d = tmp_path_factory.mktemp("bundle") / "b"
    assert main(["train", str(sim_csv), "--out", str(d), *FAST]) == 0
    return d


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip() and "━" not in ln]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


# ------------------------------------------------------------------------------------------
# 1. outputs are checked before the long work; OS errors are one line
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", ["sys", "under-file", "is-dir"])
def test_simulate_bad_out_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      case: str) -> None:
    (tmp_path / "plain").write_text("x")
    (tmp_path / "adir").mkdir()
    out = {"sys": "/sys/hibridge-test.csv", "under-file": str(tmp_path / "plain" / "o.csv"),
           "is-dir": str(tmp_path / "adir")}[case]
    assert main(["simulate", "--conversations", "2", "--out", out]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith(f"error: {out}: ")
    assert {"sys": "system directory", "under-file": "is a file, not a directory",
            "is-dir": "is a directory"}[case] in line


def test_train_refuses_bad_out_before_training(sim_csv: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "plain").write_text("x")
    for out in ("/sys/kernel/hibridge-bundle", str(tmp_path / "plain"),
                str(tmp_path / "plain" / "sub")):
        t0 = time.perf_counter()
        assert main(["train", str(sim_csv), "--out", out]) == 1
        assert time.perf_counter() - t0 < 5.0  # refused up front, not after training
        line = _one_error_line(capsys.readouterr().err)
        assert line.startswith(f"error: {out}: ")


@pytest.mark.parametrize(("argv", "message"), [
    (["features", "{data}", "--out", "/sys/f.csv"],
     "/sys/f.csv: /sys is a system directory; write the feature table elsewhere"),
    (["predict", "{bundle}", "{data}", "--out", "{tmp}"],
     "{tmp}: is a directory, and the predictions table must be a file; give a file name"),
    (["evaluate", "{data}", "--out", "{tmp}/plain"],
     "{tmp}/plain: is a file, and the results directory must be a directory; give a directory "
     "path"),
    (["tune", "{data}", "--model", "gate", "--out", "/sys/best.yaml"],
     "/sys/best.yaml: /sys is a system directory; write the params file elsewhere"),
    (["report", "{tmp}/plain"],
     "{tmp}/plain: is a file; `hibridge report` re-renders a results directory written by "
     "`hibridge evaluate`: give that directory"),
    (["simulate", "--out", "{tmp}/ok.csv", "--truth", "/proc/truth.jsonl"],
     "/proc/truth.jsonl: /proc is a system directory; write the truth file elsewhere"),
    (["import", "ami", "{ami}", "--out", "{tmp}/plain/ami.csv"],
     "{tmp}/plain/ami.csv: {tmp}/plain is a file, not a directory, so nothing can be created "
     "under it"),
    (["import", "spring", "{spring}", "--acts", "{acts}", "--out", "/sys/spring.csv"],
     "/sys/spring.csv: /sys is a system directory; write the output table elsewhere"),
    (["import", "spring", "{spring}", "--acts", "{acts}", "--out", "{tmp}/spring.txt"],
     "{tmp}/spring.txt: unsupported type '.txt' for the output table; use .csv or .jsonl"),
    (["predict", "{bundle}", "{data}", "--out", "{tmp}/p.json"],
     "{tmp}/p.json: unsupported type '.json' for the predictions table; use .csv"),
    (["replay", "{bundle}", "{data}", "--out", "{tmp}/r.xlsx"],
     "{tmp}/r.xlsx: unsupported type '.xlsx' for the replay table; use .csv"),
    (["simulate", "--out", "{tmp}/ok.csv", "--truth", "{tmp}/truth.csv"],
     "{tmp}/truth.csv: unsupported type '.csv' for the truth file; use .jsonl"),
])
def test_every_writer_checks_its_output(argv: list[str], message: str, sim_csv: Path,
                                        bundle_dir: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    """Each writer refuses its output path itself, before the work, with the check's own
    words (not a later OS error from the write, which would also be one line)."""
    (tmp_path / "plain").write_text("x")
    spring, acts = build_spring(tmp_path / "spring")
    ami = build_ami(tmp_path / "ami")
    args = [a.format(data=sim_csv, bundle=bundle_dir, tmp=tmp_path, ami=ami, spring=spring,
                     acts=acts) for a in argv]
    assert main(args) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert line == "error: " + message.format(tmp=tmp_path)
    assert not (tmp_path / "ok.csv").exists()  # nothing written on failure


def test_read_only_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                             monkeypatch: pytest.MonkeyPatch) -> None:
    """Root writes into a read-only directory anyway (this machine and CI run as root), so
    there the probe's temporary file is refused as the kernel refuses it to anyone else."""
    import tempfile

    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    if os.geteuid() == 0:
        real = tempfile.mkstemp

        def refused(*args: Any, **kwargs: Any) -> Any:
            if kwargs.get("dir") is not None and Path(kwargs["dir"]) == ro:
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))
            return real(*args, **kwargs)

        monkeypatch.setattr(tempfile, "mkstemp", refused)
    try:
        assert main(["simulate", "--conversations", "2", "--out", str(ro / "x.csv")]) == 1
        line = _one_error_line(capsys.readouterr().err)
        assert "cannot write in" in line
        assert line == f"error: {ro / 'x.csv'}: cannot write in {ro}: Permission denied"
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


def test_os_error_mid_write_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    import hibridge.data.io as io_mod

    def boom(*a: object, **k: object) -> None:
        raise PermissionError(13, "Permission denied", str(tmp_path / "x.csv"))

    monkeypatch.setattr(io_mod, "write_dataset", boom)
    assert main(["simulate", "--conversations", "2", "--out", str(tmp_path / "x.csv")]) == 1
    assert _one_error_line(capsys.readouterr().err) == \
        f"error: {tmp_path / 'x.csv'}: Permission denied"


def test_unexpected_exception_saves_traceback(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    import hibridge.simulation as sim_mod

    def boom(*a: object, **k: object) -> None:
        raise ZeroDivisionError("a bug somewhere")

    monkeypatch.setattr(sim_mod, "simulate", boom)
    assert main(["simulate", "--conversations", "2", "--out", str(tmp_path / "x.csv")]) == 1
    line = _one_error_line(capsys.readouterr().err)
    m = re.search(r"unexpected ZeroDivisionError: a bug somewhere; the traceback is in (\S+)",
                  line)
    assert m, line
    saved = Path(m.group(1))
    try:
        text = saved.read_text()
        assert "Traceback" in text and "ZeroDivisionError" in text and "boom" in text
    finally:
        saved.unlink()


def test_input_placeholder_is_never_shown(bundle_dir: Path, sim_csv: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    from hibridge.errors import DataError
    from hibridge.outputs import input_file

    with pytest.raises(DataError) as ei, input_file("data.csv"):
        raise DataError("no conversation 'x'")
    assert str(ei.value) == "data.csv: no conversation 'x'"
    # A CLI error whose origin is not a file: no "<input>:" prefix either.
    # explain on an unknown conversation: the message names the data file
    assert main(["surrogates", str(bundle_dir), str(sim_csv), "--no-plots",
                 "--max-depth", "2"]) == 0
    capsys.readouterr()
    assert main(["explain", str(bundle_dir), str(sim_csv), "--conversation", "nope",
                 "--after-turn", "1"]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert "<input>" not in line and line.startswith(f"error: {sim_csv}: ")


# ------------------------------------------------------------------------------------------
# 2. importers
# ------------------------------------------------------------------------------------------


def _ami(tmp_path: Path) -> Path:
    return build_ami(tmp_path / "ami")


def test_ami_bad_starttime_is_a_problem(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    root = _ami(tmp_path)
    f = root / "words" / "XX0001a.A.words.xml"
    f.write_text(f.read_text(encoding="latin-1").replace('starttime="1.0"', 'starttime="abc"', 1),
                 encoding="latin-1")
    out = tmp_path / "ami.csv"
    assert main(["import", "ami", str(root), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert f"{f}: word XX0001a.A.words1: starttime='abc' is not a time in seconds" in err
    assert not out.exists()


def test_ami_addressee_missing_from_meetings(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    root = _ami(tmp_path)
    f = root / "dialogueActs" / "XX0001a.A.dialog-act.xml"
    f.write_text(f.read_text(encoding="latin-1").replace('addressee="C"', 'addressee="Q"'),
                 encoding="latin-1")
    assert main(["import", "ami", str(root), "--out", str(tmp_path / "a.csv")]) == 1
    err = capsys.readouterr().err
    assert "KeyError" not in err and "Traceback" not in err
    assert "addressee Q is not a participant of meeting XX0001a" in err


def test_ami_unknown_type_id_is_reported(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    from hibridge.data.importers import ImportSummary
    from hibridge.data.importers.ami import import_ami

    root = _ami(tmp_path)
    f = root / "dialogueActs" / "XX0001a.D.dialog-act.xml"
    f.write_text(f.read_text(encoding="latin-1").replace("ami_da_6", "ami_da_99"),
                 encoding="latin-1")
    summary = ImportSummary()
    import_ami(root, summary=summary)
    # d1 (sug -> unknown id), c0 fra (mapped to nothing), c2 untimed, d2 without a type
    assert summary.counts["acts with unknown type id 'ami_da_99' (not in da-types.xml; "
                          "dropped)"] == 1
    assert summary.counts["acts of type fra (mapped to nothing; dropped)"] == 1
    assert summary.counts["untimed acts (cannot be placed in time)"] == 1
    assert summary.counts["acts without a type (dropped)"] == 1
    out = tmp_path / "a.csv"
    assert main(["import", "ami", str(root), "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert "dropped or unmapped:" in stdout and "'ami_da_99'" in stdout
    assert validate_file(out) == []


def _spring(tmp_path: Path, **kw: object) -> tuple[Path, Path]:
    return build_spring(tmp_path / "spring", **kw)


def test_spring_huge_acts_field_is_a_problem(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    ddir, acts = _spring(tmp_path)
    lines = acts.read_text().splitlines()
    lines.insert(3, "01,99,ARI,Pat," + "x" * 140_000)
    acts.write_text("\n".join(lines) + "\n")
    assert main(["import", "spring", str(ddir), "--acts", str(acts), "--out",
                 str(tmp_path / "s.csv")]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and f"{acts}:4: malformed CSV: field larger" in err


def test_spring_10mb_utterance_never_writes_an_invalid_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from _helpers_data import SPRING_DIALOGUES

    dialogues = {k: list(v) for k, v in SPRING_DIALOGUES.items()}
    dialogues["dialogue_02"][0] = "01 Com->ARI: " + "word " * 2_000_000 + "@-$"
    ddir, acts = _spring(tmp_path, dialogues=dialogues)
    out = tmp_path / "s.csv"
    assert main(["import", "spring", str(ddir), "--acts", str(acts), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "would not pass `hibridge validate`" in err and "write .jsonl" in err
    assert not out.exists() and not list(tmp_path.glob(".s.csv*"))
    # JSONL has no field limit: the same import is valid there
    outj = tmp_path / "s.jsonl"
    assert main(["import", "spring", str(ddir), "--acts", str(acts), "--out", str(outj)]) == 0
    assert validate_file(outj) == []


def test_spring_times_have_no_float_noise(tmp_path: Path) -> None:
    from _helpers_data import SPRING_DIALOGUES

    dialogues = {k: list(v) for k, v in SPRING_DIALOGUES.items()}
    # 0.1 s steps: a sum of 0.1s gives 0.30000000000000004 without rounding
    dialogues["dialogue_01"] = [f"0{i} {'ARI->Pat' if i % 2 else 'Pat->ARI'}: w @-$"
                                for i in range(1, 5)]
    acts = ["dialogue,turn,speaker,addressee,dialogue_act"] + [
        f"01,0{i},{'ARI,Pat' if i % 2 else 'Pat,ARI'},Comment" for i in range(1, 5)] + [
        "02,01,Com,ARI,Statement", "02,02,ARI,Com,statement"]
    ddir, acts_csv = _spring(tmp_path, dialogues=dialogues, acts=acts)
    out = tmp_path / "s.csv"
    assert main(["import", "spring", str(ddir), "--acts", str(acts_csv), "--out", str(out),
                 "--words-per-second", "10", "--min-duration", "0.1"]) == 0
    text = out.read_text()
    assert "0.30000000000000004" not in text and "0.3," in text
    for num in re.findall(r",(\d+\.\d+),", text):
        assert len(num.split(".")[1]) <= 6, num
    assert read_dataset(out).n_turns == 6


# ------------------------------------------------------------------------------------------
# 3. hyperparameters: non-finite and absurd sizes refused at parse time
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("item", ["lr=nan", "lr=.nan", "lr=inf", "dropout=-.inf"])
def test_set_non_finite_is_a_config_error(item: str) -> None:
    with pytest.raises(ConfigError, match="must be a finite number"):
        parse_set([item])


def test_yaml_nan_is_a_config_error(tmp_path: Path) -> None:
    p = tmp_path / "p.yaml"
    p.write_text("lr: .nan\n")
    with pytest.raises(ConfigError, match="lr must be a finite number"):
        load_params(p)


def test_train_set_nan_fails_before_training(sim_csv: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    t0 = time.perf_counter()
    assert main(["train", str(sim_csv), "--out", str(tmp_path / "b"), "--set", "lr=nan"]) == 1
    assert time.perf_counter() - t0 < 5.0
    assert "lr must be a finite number" in _one_error_line(capsys.readouterr().err)


@pytest.mark.parametrize("item", ["hidden_units=2000000000", "hidden_layers=1000",
                                  "batch_size=10000000000", "aug_copies=100000",
                                  "predictive_samples=1000000000"])
def test_absurd_sizes_are_refused(sim_csv: Path, tmp_path: Path, item: str,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", str(sim_csv), "--out", str(tmp_path / "b"), "--set", item]) == 1
    assert "must be <=" in _one_error_line(capsys.readouterr().err)


# ------------------------------------------------------------------------------------------
# 5. forged bundles
# ------------------------------------------------------------------------------------------


def _forge(est_dir: Path, edit_config=None, edit_tensors=None) -> None:
    """Rewrite the (first) network of an estimator directory with valid checksums all the way
    up (engine, estimator.json, bundle.json): a crafted file, not damage."""
    from safetensors.torch import load_file

    from hibridge.models.persistence import (
        CONFIG_FILE,
        WEIGHTS_FILE,
        safetensors_bytes,
        sha256_file,
        sha256_json,
    )

    engine = est_dir / "engine"
    model_dir = engine / "member0" if (engine / "member0").is_dir() else engine
    doc = json.loads((model_dir / CONFIG_FILE).read_text())
    if edit_config:
        edit_config(doc["config"])
    if edit_tensors:
        t = load_file(str(model_dir / WEIGHTS_FILE))
        edit_tensors(t)
        (model_dir / WEIGHTS_FILE).write_bytes(safetensors_bytes(t, {"kind": doc["kind"]}))
    doc["config_sha256"] = sha256_json(doc["config"])
    doc["files"] = {WEIGHTS_FILE: sha256_file(model_dir / WEIGHTS_FILE)}
    (model_dir / CONFIG_FILE).write_text(json.dumps(doc))
    est = json.loads((est_dir / "estimator.json").read_text())
    est["config"]["engine_files"] = {p.relative_to(est_dir).as_posix(): sha256_file(p)
                                     for p in sorted(engine.rglob("*")) if p.is_file()}
    est["config_sha256"] = sha256_json(est["config"])
    (est_dir / "estimator.json").write_text(json.dumps(est))
    bundle_json = est_dir.parent / "bundle.json"
    top = json.loads(bundle_json.read_text())
    top["files"][f"{est_dir.name}/estimator.json"] = sha256_file(est_dir / "estimator.json")
    bundle_json.write_text(json.dumps(top))


def _copy(bundle_dir: Path, tmp_path: Path) -> Path:
    import shutil

    dst = tmp_path / "forged"
    shutil.copytree(bundle_dir, dst)
    return dst


def test_nan_weights_are_refused(bundle_dir: Path, sim_csv: Path, tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    from hibridge.models.bundle import load_bundle

    b = _copy(bundle_dir, tmp_path)

    def poison(t: dict[str, torch.Tensor]) -> None:
        k = next(k for k in sorted(t) if k.startswith("param."))
        t[k] = t[k].clone()
        t[k].view(-1)[0] = float("nan")

    _forge(b / "model", edit_tensors=poison)
    with pytest.raises(BundleError, match="non-finite value"):
        load_bundle(b)
    assert main(["predict", str(b), str(sim_csv)]) == 1
    assert "NaN or infinity" in _one_error_line(capsys.readouterr().err)


def test_huge_hidden_units_refused_before_allocating(bundle_dir: Path, tmp_path: Path) -> None:
    from hibridge.models.bundle import load_bundle

    b = _copy(bundle_dir, tmp_path)

    def huge(cfg: dict) -> None:
        cfg["params"]["hidden_units"] = 2_000_000_000
        cfg["spec"]["hidden_units"] = 2_000_000_000

    _forge(b / "model", edit_config=huge)
    t0 = time.perf_counter()
    with pytest.raises(BundleError, match="hidden_units = 2000000000 is outside"):
        load_bundle(b)
    assert time.perf_counter() - t0 < 5.0  # the 8 GB allocation took 58 s


def test_architecture_larger_than_its_weights_is_refused(bundle_dir: Path,
                                                         tmp_path: Path) -> None:
    from hibridge.models.bundle import load_bundle

    b = _copy(bundle_dir, tmp_path)

    def bigger(cfg: dict) -> None:
        cfg["params"]["hidden_units"] = 60_000
        cfg["spec"]["hidden_units"] = 60_000
        cfg["spec"]["hidden_layers"] = 3
        cfg["params"]["hidden_layers"] = 3

    _forge(b / "gate", edit_config=bigger)
    with pytest.raises(BundleError, match="needs at least"):
        load_bundle(b)


def test_weight_files_are_byte_reproducible(tmp_path: Path) -> None:
    """Equal tensors -> identical bytes and checksums (safetensors' own writer orders the
    metadata by a randomised hash map); each save is a fresh process in the issue's report,
    so vary the insertion order and call save twice."""
    from safetensors.torch import load_file

    from hibridge.models.persistence import write_model_files

    t1 = {"b": torch.ones(3), "a": torch.arange(6.0).reshape(2, 3), "c": torch.zeros(0)}
    t2 = {"c": torch.zeros(0), "a": torch.arange(6.0).reshape(2, 3), "b": torch.ones(3)}
    write_model_files(tmp_path / "m1", "gate", {"x": 1}, t1)
    write_model_files(tmp_path / "m2", "gate", {"x": 1}, t2)
    b1 = (tmp_path / "m1" / "weights.safetensors").read_bytes()
    b2 = (tmp_path / "m2" / "weights.safetensors").read_bytes()
    assert b1 == b2
    assert hashlib.sha256(b1).hexdigest() == hashlib.sha256(b2).hexdigest()
    assert (tmp_path / "m1" / "model.json").read_bytes() == \
        (tmp_path / "m2" / "model.json").read_bytes()
    back = load_file(str(tmp_path / "m1" / "weights.safetensors"))
    assert torch.equal(back["a"], t1["a"]) and back["c"].shape == (0,)


def test_saving_a_bundle_twice_gives_equal_checksums(bundle_dir: Path, tmp_path: Path) -> None:
    from hibridge.models.bundle import load_bundle

    b = load_bundle(bundle_dir)
    b.save(tmp_path / "one")
    b.save(tmp_path / "two")
    one = sorted(p.relative_to(tmp_path / "one") for p in (tmp_path / "one").rglob("*.safetensors"))
    assert len(one) >= 2  # the gate's and the model's weights at least
    for rel in one:
        assert (tmp_path / "one" / rel).read_bytes() == (tmp_path / "two" / rel).read_bytes()
    for part in ("gate", "model"):  # so the checksums of the estimators agree as well
        a = json.loads((tmp_path / "one" / part / "estimator.json").read_text())
        b2 = json.loads((tmp_path / "two" / part / "estimator.json").read_text())
        assert a["config"]["engine_files"] == b2["config"]["engine_files"]


# ------------------------------------------------------------------------------------------
# 7. output for people
# ------------------------------------------------------------------------------------------


def test_stats_json_ends_with_newline(sim_csv: Path, capfd: pytest.CaptureFixture[str]) -> None:
    assert main(["stats", str(sim_csv), "--json"]) == 0
    out = capfd.readouterr().out
    assert out.endswith("}\n")
    json.loads(out)


def test_stats_explains_its_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data, truth = tmp_path / "d.csv", tmp_path / "t.jsonl"
    assert main(["simulate", "--conversations", "3", "--out", str(data), "--truth",
                 str(truth)]) == 0
    capsys.readouterr()
    assert main(["stats", str(data), "--truth", str(truth)]) == 0
    out = capsys.readouterr().out
    assert "bayes-optimal empirical hit@1:" in out
    assert "bayes-optimal empirical hit@k = that same ranking scored against" in out
    assert "speak ratio = robot turns / turns" in out


# ------------------------------------------------------------------------------------------
# 6. no silent overwrite; models/ default and the latest bundle
# ------------------------------------------------------------------------------------------


def test_retrain_refuses_to_replace_a_bundle_and_its_surrogates(
        sim_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import shutil

    b = tmp_path / "b"
    assert main(["train", str(sim_csv), "--out", str(b), *FAST]) == 0
    (b / "surrogates").mkdir()
    (b / "surrogates" / "SPEAK.png").write_bytes(b"png")
    capsys.readouterr()
    before = (b / "bundle.json").read_bytes()
    assert main(["train", str(sim_csv), "--out", str(b), *FAST]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert "already holds a trained addressee-first-deterministic bundle" in line
    assert "surrogate trees" in line and "--force" in line
    assert (b / "bundle.json").read_bytes() == before and (b / "surrogates").is_dir()
    assert main(["train", str(sim_csv), "--out", str(b), *FAST,
                 "--force"]) == 0
    assert not (b / "surrogates").exists()
    # a folder hibridge did not write is never replaced, even with --force
    other = tmp_path / "notes"
    other.mkdir()
    (other / "mine.txt").write_text("keep")
    assert main(["train", str(sim_csv), "--out", str(other), "--force"]) == 1
    assert (other / "mine.txt").read_text() == "keep"
    shutil.rmtree(b)


def test_evaluate_refuses_a_foreign_non_empty_out(sim_csv: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "res"
    out.mkdir()
    (out / "paper.tex").write_text("x")
    t0 = time.perf_counter()
    assert main(["evaluate", str(sim_csv), "--out", str(out), "--folds", "2"]) == 1
    assert time.perf_counter() - t0 < 5.0
    line = _one_error_line(capsys.readouterr().err)
    assert "is not empty (paper.tex) and is not a hibridge results directory" in line


def test_surrogates_refuse_a_foreign_out(bundle_dir: Path, sim_csv: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "elsewhere"
    out.mkdir()
    (out / "x.txt").write_text("x")
    assert main(["surrogates", str(bundle_dir), str(sim_csv), "--out", str(out),
                 "--no-plots"]) == 1
    assert "is not a hibridge bundle" in _one_error_line(capsys.readouterr().err)


def test_train_without_out_and_the_latest_bundle(sim_csv: Path, tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    assert main(["predict", str(sim_csv)]) == 1
    assert "no trained bundle under models/" in _one_error_line(capsys.readouterr().err)
    assert main(["train", str(sim_csv), *FAST]) == 0
    assert main(["train", str(sim_csv), *FAST, "--bayesian"]) == 0
    made = sorted(p.name for p in (tmp_path / "models").iterdir())
    assert len(made) == 2
    assert all(re.fullmatch(r"\d{8}-\d{6}-addressee-first-(deterministic|bayesian)(-\d+)?", n)
               for n in made), made
    capsys.readouterr()
    # the latest (the Bayesian one, trained second) is used when BUNDLE is omitted
    from hibridge.commands._bundles import latest_bundle

    assert latest_bundle().name.endswith("bayesian") or latest_bundle().name.endswith("-2")
    assert main(["predict", str(sim_csv), "--limit", "1"]) == 0
    assert "addressee-first-bayesian" in capsys.readouterr().out
    assert main(["predict", str(latest_bundle())]) == 1  # a bundle but no DATA
    assert "missing argument DATA" in _one_error_line(capsys.readouterr().err)


# ------------------------------------------------------------------------------------------
# 7. output for people
# ------------------------------------------------------------------------------------------


def test_piped_tables_are_not_cut(bundle_dir: Path, sim_csv: Path, tmp_path: Path) -> None:
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    env.pop("COLUMNS", None)
    r = subprocess.run([sys.executable, "-m", "hibridge.cli", "predict", str(bundle_dir),
                        str(sim_csv), "--limit", "3"], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "mall-00000" in r.stdout
    assert re.search(r"(Question|Statement|Answer|Acknowledgement|Follow-up)\|(ALL|INDIVIDUAL)",
                     r.stdout)
    assert max(len(x) for x in r.stdout.splitlines()) > 80


def test_predict_json(bundle_dir: Path, sim_csv: Path,
                      capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["predict", str(bundle_dir), str(sim_csv), "--json", "--limit", "2"]) == 0
    recs = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(recs) == 2 and recs[0]["conversation_id"] == "mall-00000"
    assert abs(sum(v for k, v in recs[0].items() if k.startswith("p_") and k != "p_speak")
               - 1.0) < 1e-5


def test_help_shows_real_metavars(capsys: pytest.CaptureFixture[str]) -> None:
    for cmd in (["train"], ["explain"], ["evaluate"], ["import", "ami"], ["shell"]):
        assert main([*cmd, "--help"]) == 0
        out = capsys.readouterr().out
        for bad in ("<bool>", "<str>", "<int>", "<path>", "<list[str]>", "{data}", "{file}"):
            assert bad not in out, (cmd, bad)
    assert main(["train", "--help"]) == 0
    out = capsys.readouterr().out
    assert "train [OPTIONS] DATA" in out
    assert "KEY=VALUE" in out and "INTEGER" in out
    assert main(["explain", "--help"]) == 0
    assert "[OPTIONS] [BUNDLE] DATA" in capsys.readouterr().out


def test_serve_reports_a_taken_port_before_announcing(bundle_dir: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["serve", str(bundle_dir), "--port", str(port)]) == 1
    err = capsys.readouterr().err
    assert "serving" not in err
    assert f"cannot listen on 127.0.0.1:{port}: Address already in use" in \
        _one_error_line(err)


# ------------------------------------------------------------------------------------------
# audit: outputs that would destroy inputs, outputs checked before the work, counts, messages
# ------------------------------------------------------------------------------------------


def _digest(*paths: Path) -> dict[str, str]:
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in paths if p.exists()}


def test_features_out_equal_to_input_is_refused(sim_csv: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "d.csv"
    data.write_bytes(sim_csv.read_bytes())
    before = _digest(data)
    assert main(["features", str(data), "--out", str(tmp_path / "." / "d.csv")]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert "--out is the input FILE" in line and _digest(data) == before


def test_features_out_must_be_csv(sim_csv: Path, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["features", str(sim_csv), "--out", str(tmp_path / "f.jsonl")]) == 1
    assert "unsupported type '.jsonl' for the feature table; use .csv" in _one_error_line(
        capsys.readouterr().err)
    assert not (tmp_path / "f.jsonl").exists()


def test_import_spring_out_equal_to_acts_is_refused(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    ddir, acts = _spring(tmp_path)
    before = _digest(acts)
    assert main(["import", "spring", str(ddir), "--acts", str(acts), "--out", str(acts)]) == 1
    assert "--out is the input --acts" in _one_error_line(capsys.readouterr().err)
    assert _digest(acts) == before


def test_simulate_out_equal_to_truth_is_refused(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    s = tmp_path / "s.jsonl"
    s.write_text("precious\n")
    assert main(["simulate", "--conversations", "2", "--out", str(s), "--truth", str(s)]) == 1
    assert "--truth is also the output --out" in _one_error_line(capsys.readouterr().err)
    assert s.read_text() == "precious\n" and sorted(tmp_path.iterdir()) == [s]


def test_predict_and_replay_out_equal_to_data_are_refused(
        sim_csv: Path, bundle_dir: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "d.csv"
    data.write_bytes(sim_csv.read_bytes())
    before = _digest(data)
    for cmd in ("predict", "replay"):
        assert main([cmd, str(bundle_dir), str(data), "--out", str(data)]) == 1
        assert "--out is the input DATA" in _one_error_line(capsys.readouterr().err)
        assert _digest(data) == before


@pytest.mark.parametrize("case", ["is-dir", "under-file"])
def test_replay_bad_out_is_refused_before_replaying(
        sim_csv: Path, bundle_dir: Path, tmp_path: Path, case: str, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import hibridge.runtime.replay as rp

    (tmp_path / "plain").write_text("x")
    out = tmp_path if case == "is-dir" else tmp_path / "plain" / "r.csv"

    def never(*a: object, **k: object) -> None:
        raise AssertionError("replayed before checking --out")

    monkeypatch.setattr(rp, "replay", never)
    assert main(["replay", str(bundle_dir), str(sim_csv), "--out", str(out)]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith(f"error: {out}: ")


def test_train_tagger_out_is_checked_before_training(
        sim_csv: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import hibridge.runtime.tagger as tg

    def never(*a: object, **k: object) -> None:
        raise AssertionError("trained before checking --out")

    monkeypatch.setattr(tg, "train_tagger", never)
    monkeypatch.setattr(tg, "cross_validate", never)
    (tmp_path / "plain").write_text("x")
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    tagger = tmp_path / "tagger"
    tagger.mkdir()
    (tagger / "tagger.json").write_text("{}")
    cases = [(tmp_path / "plain" / "t", "is a file, not a directory"),
             (other, "is not empty and is not a hibridge tagger directory"),
             (tagger, "already holds a trained tagger; training would replace it: add --force")]
    for out, message in cases:
        before = _digest(*[p for p in tmp_path.rglob("*") if p.is_file()])
        assert main(["train-tagger", str(sim_csv), "--out", str(out)]) == 1
        assert message in _one_error_line(capsys.readouterr().err)
        assert _digest(*[p for p in tmp_path.rglob("*") if p.is_file()]) == before


def test_shell_record_refuses_a_table_it_did_not_write(
        sim_csv: Path, bundle_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import io

    table = tmp_path / "table.csv"
    table.write_bytes(sim_csv.read_bytes())
    before = _digest(table)
    monkeypatch.setattr("sys.stdin", io.StringIO("alice: hello robot\n"))
    assert main(["shell", str(bundle_dir), "--record", str(table)]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert "already exists and is not a session recorded by `hibridge shell`" in line
    assert "add --force" in line and _digest(table) == before
    assert not (tmp_path / "table.decisions.jsonl").exists()
    # --force replaces anything, an earlier recording included
    rec = tmp_path / "s.csv"
    for extra in ([], ["--force"]):
        monkeypatch.setattr("sys.stdin", io.StringIO("alice: hello robot\n"))
        assert main(["shell", str(bundle_dir), "--record", str(rec), *extra]) == 0
    monkeypatch.setattr("sys.stdin", io.StringIO("alice: hello robot\n"))
    assert main(["shell", str(bundle_dir), "--record", str(table), "--force"]) == 0
    assert read_dataset(table).conversations[0].conversation_id == "live-session"


def test_shell_record_refuses_an_earlier_recording_without_force(
        bundle_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import io

    from hibridge.runtime.export import decisions_path

    rec = tmp_path / "rec3.csv"
    monkeypatch.setattr("sys.stdin", io.StringIO("alice: hello robot\nbob: where is it?\n"))
    assert main(["shell", str(bundle_dir), "--names", "alice,bob", "--no-explain",
                 "--record", str(rec)]) == 0
    turns = len(read_dataset(rec).conversations[0].turns)
    assert turns >= 2
    capsys.readouterr()
    before = _digest(rec, decisions_path(rec))
    monkeypatch.setattr("sys.stdin", io.StringIO("alice: thanks\n"))
    assert main(["shell", str(bundle_dir), "--names", "alice,bob", "--no-explain",
                 "--record", str(rec)]) == 1
    captured = capsys.readouterr()
    assert _one_error_line(captured.err) == (
        f"error: {rec}: already holds a session recorded by hibridge shell ({turns} turns); "
        "add --force to replace it, or record to another file")
    assert "p(speak)" not in captured.out  # refused before the first line
    assert _digest(rec, decisions_path(rec)) == before
    monkeypatch.setattr("sys.stdin", io.StringIO("alice: thanks\n"))
    assert main(["shell", str(bundle_dir), "--names", "alice,bob", "--no-explain",
                 "--record", str(rec), "--force"]) == 0
    assert [t.text for t in read_dataset(rec).conversations[0].turns
            if t.speaker != "robot"] == ["thanks"]  # replaced by the new session


def test_shell_record_under_a_file_fails_before_the_first_line(
        bundle_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import io

    (tmp_path / "plain").write_text("x")
    monkeypatch.setattr("sys.stdin", io.StringIO("alice: hello robot\n"))
    out = tmp_path / "plain" / "s.csv"
    assert main(["shell", str(bundle_dir), "--record", str(out)]) == 1
    captured = capsys.readouterr()
    assert _one_error_line(captured.err).startswith(f"error: {out}: ")
    assert "p(speak)" not in captured.out  # no turn was handled


def test_import_spring_empty_dialogue_is_not_counted(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    ddir, acts = _spring(tmp_path)
    (ddir / "dialogue_03.txt").write_text("")
    out = tmp_path / "spc.csv"
    assert main(["import", "spring", str(ddir), "--acts", str(acts), "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert f"wrote {out}: 2 conversations" in stdout
    assert "empty dialogue files (no turns; dropped: dialogue_03.txt)" in stdout
    assert len(read_dataset(out)) == 2


def test_train_on_one_conversation_reports_the_turn_split(
        sim_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from dataclasses import replace

    from hibridge.data.io import write_dataset
    from hibridge.data.schema import Conversation, Dataset

    ds = read_dataset(sim_csv)
    turns, offset = [], 0.0
    for conv in ds.conversations[:4]:  # four conversations laid end to end: one long one
        names = {h: f"p{i}" for i, h in enumerate(conv.humans)}  # at most 3 people
        for t in conv.turns:
            turns.append(replace(t, turn=len(turns) + 1, start=t.start + offset,
                                 end=t.end + offset, speaker=names.get(t.speaker, t.speaker),
                                 addressee=names.get(t.addressee or "", t.addressee)))
        offset = max(t.end for t in turns) + 1.0
    data = tmp_path / "one.csv"
    write_dataset(Dataset([Conversation("only", turns)]), data)
    assert main(["train", str(data), "--out", str(tmp_path / "b"), *FAST]) == 0
    out = capsys.readouterr().out
    assert "conversation-grouped" not in out
    assert out.count("turn split: too few conversations to hold whole ones out") == 2


def test_evaluate_bad_split_is_refused_before_the_header(
        sim_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", str(sim_csv), "--out", str(tmp_path / "r"), "--split",
                 "word"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "unknown --split 'word'; choose conversation or turn" in _one_error_line(
        captured.err)
    assert not (tmp_path / "r").exists()


def test_predict_help_does_not_claim_zero_mi_for_ensembles(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["predict", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "0 for deterministic models" not in text
    assert "5-member ensemble" in text


def test_report_with_damaged_predictions_says_how_to_recompute(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import hibridge.evaluation.report as rep
    from hibridge.evaluation.results import Predictions

    bad = tmp_path / "predictions.npz"
    bad.write_bytes(b"\x80\x04garbage" * 10)

    def render(directory: Path, progress: object = None) -> list[Path]:
        Predictions.load(Path(directory) / "predictions.npz")
        return []

    monkeypatch.setattr(rep, "render_report", render)
    assert main(["report", str(tmp_path)]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith(f"error: {bad}: is damaged")
    assert "allow_pickle" not in line and "hibridge evaluate" in line


def test_ensemble_members_report_progress_as_their_own_tasks(
        sim_csv: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import functools

    import hibridge.commands._progress as pl

    monkeypatch.setattr(pl, "ProgressLines", functools.partial(pl.ProgressLines, interval=0.0))
    assert main(["train", str(sim_csv), "--out", str(tmp_path / "b"), *FAST]) == 0
    err = capsys.readouterr().err
    name = "addressee-first-deterministic"
    for m in range(1, 6):
        assert f"train {name} member {m}/5: 2/2 (100%)" in err, err
        assert re.search(rf"train {name} member {m}/5: 2/2 .* - done", err), err
    assert not re.search(rf"train {name}: \d", err)  # no shared task that finishes early


def test_a_sequential_evaluate_logs_each_fold_models_epochs(
        sim_csv: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """With stderr not a terminal, ``--workers 1`` printed a line per finished (fold, model)
    only, so a long fit was silent; its epochs now go to the log under the fold's name."""
    import functools

    import hibridge.commands._progress as pl

    monkeypatch.setattr(pl, "ProgressLines", functools.partial(pl.ProgressLines, interval=0.0))
    assert main(["evaluate", str(sim_csv), "--out", str(tmp_path / "r"), "--structures",
                 "flat", "--inference", "deterministic", "--baselines", "prior", "--folds",
                 "2", "--workers", "1", *FAST]) == 0
    err = capsys.readouterr().err
    for fold in (1, 2):
        assert re.search(rf"fold {fold}/2 gate: [^\n]*: 2/2 \(100%\), [^\n]* - done", err), err
        assert re.search(rf"fold {fold}/2 flat-deterministic: [^\n]*member 5/5: 2/2", err), err


def _parallel_evaluate(sim_csv: Path, tmp_path: Path, epochs: int,
                       gate_epochs: int) -> tuple[list[str], dict[str, str]]:
    """The command and environment of a 2-worker evaluate of the flat nets, to be signalled."""
    import sys

    params = tmp_path / "p.yaml"
    params.write_text(f"behaviour:\n  max_epochs: {epochs}\ngate:\n  max_epochs: {gate_epochs}\n")
    cmd = [sys.executable, "-m", "hibridge.cli", "evaluate", str(sim_csv), "--out",
           str(tmp_path / "r"), "--structures", "flat", "--inference", "all", "--baselines",
           "prior", "--folds", "2", "--params", str(params), "--workers", "2"]
    return cmd, {**os.environ, "OMP_NUM_THREADS": "1",
                 "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}


@pytest.mark.slow
def test_ctrl_c_on_a_parallel_evaluate_is_one_line_and_leaves_no_worker(sim_csv: Path,
                                                                          tmp_path: Path) -> None:
    """SIGINT while two worker processes train: one line on stderr, exit 130, no traceback
    from the workers, and the same command then finishes the run."""
    import signal
    import subprocess

    cmd, env = _parallel_evaluate(sim_csv, tmp_path, epochs=100, gate_epochs=40)
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=env)
    deadline = time.monotonic() + 60
    while not (tmp_path / "r").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(3)  # the workers are training
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines()[-1].startswith("error: interrupted. Outputs are written")
    again = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert again.returncode == 0, again.stderr  # resumed from the checkpointed folds


@pytest.mark.slow
def test_sigterm_on_a_parallel_evaluate_stops_its_workers_too(sim_csv: Path,
                                                              tmp_path: Path) -> None:
    """``kill PID`` (what ``timeout`` or a batch scheduler sends) ended the parent at once and
    left its two workers and the resource tracker running, re-parented to init, for minutes.
    It is now taken as Ctrl-C is: one line, the workers stopped, exit 143."""
    import signal
    import subprocess

    cmd, env = _parallel_evaluate(sim_csv, tmp_path, epochs=300, gate_epochs=100)
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=env)

    def children() -> set[int]:
        path = Path(f"/proc/{p.pid}/task/{p.pid}/children")
        return {int(c) for c in path.read_text().split()} if path.exists() else set()

    deadline = time.monotonic() + 90
    while len(children()) < 3 and time.monotonic() < deadline:  # 2 workers + the tracker
        time.sleep(0.2)
    workers = children()
    assert len(workers) >= 3, workers
    time.sleep(2)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143, err
    assert "Traceback" not in err, err
    assert err.strip().splitlines()[-1].startswith("error: stopped (SIGTERM). Outputs are "
                                                   "written whole or not at all"), err
    deadline = time.monotonic() + 20
    while any(Path(f"/proc/{c}").exists() for c in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    def ours(pid: int) -> bool:  # still a worker of that run (a pid is not reused so soon)
        try:
            return "multiprocessing" in Path(f"/proc/{pid}/cmdline").read_text(errors="replace")
        except OSError:
            return False

    assert [c for c in workers if ours(c)] == []


@pytest.mark.parametrize("command", ["predict", "replay"])
@pytest.mark.parametrize("inside", ["bundle.json", "model/engine/member0/weights.safetensors",
                                    "new.csv"])
def test_an_output_inside_the_bundle_is_refused_and_the_bundle_kept(
        command: str, inside: str, sim_csv: Path, bundle_dir: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    """`predict B D --out B/bundle.json` wrote the predictions over the bundle's own file and
    the bundle was lost; an output anywhere inside the bundle is refused before the work."""
    import shutil

    b = tmp_path / "b"
    shutil.copytree(bundle_dir, b)
    before = {p.relative_to(b): p.read_bytes() for p in b.rglob("*") if p.is_file()}
    out = b / inside
    if not out.name.endswith(".csv"):  # the suffix check comes first: make it pass
        out = out.with_suffix(".csv")
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text("precious")
        before[out.relative_to(b)] = b"precious"
    assert main([command, str(b), str(sim_csv), "--out", str(out)]) == 1
    assert _one_error_line(capsys.readouterr().err) == (
        f"error: {out}: --out is inside the input BUNDLE ({b}); writing it would damage "
        f"BUNDLE: give --out a path outside it")
    assert {p.relative_to(b): p.read_bytes() for p in b.rglob("*") if p.is_file()} == before


# ------------------------------------------------------------------------------------------
# seeds: the range NumPy and scikit-learn take, and the seeds derived from the largest
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("command", [
    ["simulate", "--scenario", "mall", "--out", "x.csv"], ["train", "d.csv", "--out", "b"],
    ["evaluate", "d.csv", "--out", "r"], ["tune", "d.csv", "--out", "t.yaml"],
    ["surrogates", "b", "d.csv"], ["train-tagger", "d.csv", "--out", "tg"],
    ["demo", "--out", "dd"]])
@pytest.mark.parametrize("seed, words", [("-1", "greater than or equal to 0"),
                                         ("4294967296", "less than or equal to 4294967295")])
def test_a_seed_out_of_range_is_a_usage_error_before_anything_runs(
        command: list[str], seed: str, words: str, tmp_path: Path, capsys: Any,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A seed of -1 or 2**32 was "unexpected ValueError ... please report it" from deep inside
    the first split or the simulator, after `demo` had made its output folder and `tune`
    printed its header."""
    monkeypatch.chdir(tmp_path)
    assert main([*command, "--seed", seed]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert f"Invalid value for '--seed': Input should be {words}" in line
    assert list(tmp_path.iterdir()) == []


def test_the_largest_seed_trains_and_its_derived_seeds_fold_into_range(sim_csv: Path,
                                                                         tmp_path: Path) -> None:
    """Seeds derived from the user's (seed * 1000 + fold, one per member) pass 2**32 - 1;
    scikit-learn refused them. They are folded back where scikit-learn takes one, and a seed
    below 2**32 is passed as it is (every figure made with a small seed is unchanged)."""
    from hibridge._seeds import MAX_SEED, sklearn_seed
    from hibridge.evaluation.splits import stratified_folds, train_validation_split
    from hibridge.features import decision_points

    assert sklearn_seed(12345) == 12345 and sklearn_seed(MAX_SEED * 1000 + 3) < 2**32
    dp = decision_points(read_dataset(sim_csv))
    big = MAX_SEED * 1000 + 9
    assert [te.tolist() for _, te in stratified_folds(dp.behaviour, dp.conversation_id, 2, big)] \
        == [te.tolist() for _, te in stratified_folds(dp.behaviour, dp.conversation_id, 2,
                                                      sklearn_seed(big))]
    train_validation_split(dp.behaviour, dp.conversation_id, 0.2, big)
    assert main(["train", str(sim_csv), "--seed", str(MAX_SEED), "--out", str(tmp_path / "b"),
                 *FAST]) == 0


@pytest.mark.parametrize("seed, words", [(-1, "seed must be 0 or more, got -1"),
                                         ("3", "seed must be an integer, got '3'")])
def test_an_estimator_refuses_a_seed_that_is_not_one(sim_csv: Path, seed: Any,
                                                     words: str) -> None:
    from hibridge.errors import HyperparameterError
    from hibridge.estimators import make_estimator
    from hibridge.features import decision_points

    dp = decision_points(read_dataset(sim_csv))
    with pytest.raises(HyperparameterError, match=f": {re.escape(words)}$"):
        make_estimator("logreg", seed=seed).fit(dp.X[dp.behaviour >= 0],
                                                dp.behaviour[dp.behaviour >= 0])
