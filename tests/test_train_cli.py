"""The training commands refuse bad input when the command line is read (one line, exit 2), before any
data is read or any weights are written: an untrained model must never replace a trained one. Every
call writes into a temporary folder, so a check that failed to refuse could not touch the committed
weights either."""

from __future__ import annotations

import argparse

import pytest

from hilo import cli
from hilo.core import cli_args
from hilo.intention import train as intention_train
from hilo.intention.predictor import WEIGHTS_DIR as INTENTION_WEIGHTS
from hilo.planner import train_policy


def _refused(main, argv, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, says",
    [
        (["humim", "--epochs", "-1"], "--epochs: must be at least 1"),  # ran no epoch and saved, exit 0
        (["humim", "--epochs", "0"], "--epochs: must be at least 1"),  # silently meant the default
        (["humim", "--hidden", "0"], "--hidden: must be at least 1"),
        (["humim", "--device", "bogus"], "no torch device"),
        (["coupling", "--hidden", "8"], "does not use --hidden"),  # coupling kept its own sizes
        (["coupling", "--finetune-tracked"], "does not use --finetune-tracked"),
        (["humim", "--ethucy-loo", "--finetune-tracked"], "does not use --ethucy-loo"),
        (["humim", "--finetune-tracked", "--history", "3"], "does not use --history"),
    ],
)
def test_train_humim_and_coupling_refuse_options_that_cannot_work(argv, says, tmp_path, capsys):
    assert says in _refused(intention_train.main, [*argv, "--out", str(tmp_path)], capsys)
    assert not any(tmp_path.iterdir())


def test_fine_tuning_refuses_a_model_fine_tuned_already(tmp_path, capsys):
    """The committed humim is fine-tuned: run again on it, the second step fine-tuned it twice and
    saved the fine-tuned model as humim_mocap."""
    argv = ["humim", "--finetune-tracked", "--init", str(INTENTION_WEIGHTS), "--out", str(tmp_path)]
    assert "fine-tuned already" in _refused(intention_train.main, argv, capsys)


def test_an_output_folder_that_cannot_be_written_is_refused_first(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    err = _refused(intention_train.main, ["humim", "--out", str(blocker / "sub")], capsys)
    assert "--out" in err and "cannot create" in err


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--epochs", "0"], "--epochs: must be at least 1"),
        (["--max-test", "0"], "--max-test: must be at least 1"),  # saved a NaN test L1 in the metrics
        (["--layers", '[["fc",128]'], "--layers"),  # malformed JSON, found after the demonstrations
        (["--layers", '[["conv",128]]'], "('fc', n) or ('lstm', n)"),
        (["--budget-s", "-1"], "--budget-s must be a number of seconds >= 0"),
        (["--layers", '[["fc",null]]'], "--layers"),  # a TypeError's traceback
    ],
)
def test_train_policy_refuses_bad_options_before_building_demonstrations(argv, says, tmp_path, capsys):
    full = [*argv, "--out", str(tmp_path / "out"), "--cache", str(tmp_path / "cache")]
    assert says in _refused(train_policy.main, full, capsys)
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())


def test_missing_data_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("HILO_DATA", str(tmp_path))  # a data folder without the walking trials
    assert cli.main(["train", "humim", "--out", str(tmp_path / "w"), "--epochs", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hilo train humim: ") and "does not exist" in err and "Traceback" not in err


def test_cli_arg_types():
    assert cli_args.positive_int("3") == 3 and cli_args.non_negative_int("0") == 0
    for bad in ("0", "-2", "x"):
        with pytest.raises(argparse.ArgumentTypeError):
            cli_args.positive_int(bad)
    assert cli_args.torch_device("cpu") == "cpu" and cli_args.torch_device("auto") == "auto"
    with pytest.raises(argparse.ArgumentTypeError):
        cli_args.torch_device("xla")
