"""Bad input to an eval, a bench or the router is refused in one line on stderr naming the problem,
with exit status 2 (argparse's rule, and `hilo`'s dispatcher's for `hilo.core.cli_args.UsageError`, a
configuration that does not load and missing shared data), not a traceback and exit 1. Each case fails
before any work: none needs the shared data."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hilo import cli

CASES = [
    (["bench", "planner", "--planner-config", "/nonexistent.toml"], "/nonexistent.toml does not exist"),
    (
        ["eval", "following", "--planner-config", "/nonexistent.toml", "--max-tracks", "1", "--seeds", "1"],
        "/nonexistent.toml does not exist",
    ),
    (["eval", "pendulum", "--seeds", "0"], "--seeds: must be at least 1"),
    (["eval", "pendulum", "--max-iters", "0"], "--max-iters: must be at least 1"),
    (["eval", "squat", "--iterations", "0"], "--iterations: must be at least 1"),
    (["bench", "pilco", "--tasks", "bogus"], "bogus: expected comma-separated names of pendulum, assist"),
    (["bench", "pilco", "--methods", "lbfgs,newton"], "newton: expected"),
    (["bench", "planner", "--samples", "0"], "--samples: must be at least 1"),
    (["bench", "chain", "--rates", "abc"], "--rates: 'abc' is not a number"),
    (["bench", "chain", "--rates", "1,-2"], "--rates: must be a number > 0"),
    (["eval", "tracking", "--walking", "/nonexistent"], "/nonexistent: no such folder"),
    (["eval", "tracking", "--scans", "/nonexistent.npz"], "/nonexistent.npz: no such file"),
    (["eval", "prediction", "--walking", "/nonexistent"], "/nonexistent: no such folder"),
    (["eval", "prediction", "--ethucy", "/nonexistent"], "/nonexistent: no such folder"),
    (["bench", "sensing", "--scans", "/nonexistent.npz"], "/nonexistent.npz: no such file"),
    (["bench", "intention", "--weights", "/nonexistent"], "/nonexistent: no such folder"),
    (["eval", "base-response", "/nonexistent.mcap", "--json"], "No such file or directory"),
]


def _refused(argv, capsys) -> str:
    try:
        rc = cli.main(argv)
    except SystemExit as e:  # argparse's refusal
        rc = e.code
    out, err = capsys.readouterr()
    assert rc == 2, err
    assert out == ""  # nothing on stdout, where the table and the JSON line go
    assert "Traceback" not in err
    return err.strip().splitlines()[-1]


@pytest.mark.parametrize("argv, says", CASES, ids=[" ".join(a[:3]) for a, _ in CASES])
def test_bad_arguments_are_one_line_and_exit_2(argv, says, capsys):
    assert says in _refused(argv, capsys)


def test_folders_without_what_they_should_hold_are_refused(tmp_path, capsys):
    # an ETH/UCY folder without the leave-one-out layout ("need at least one array to concatenate")
    line = _refused(["eval", "prediction", "--ethucy", str(tmp_path)], capsys)
    assert line.startswith("hilo eval prediction: --ethucy") and "/test/*.txt" in line
    line = _refused(["eval", "prediction", "--walking", str(tmp_path)], capsys)
    assert "no pelvis-format *.csv trials" in line
    line = _refused(["eval", "tracking", "--walking", str(tmp_path), "--trial", "bogus"], capsys)
    assert line.startswith("hilo eval tracking: no walking trials") and "bogus" in line
    line = _refused(["bench", "intention", "--weights", str(tmp_path)], capsys)
    assert line.startswith("hilo bench intention: --weights: no weights 'humim'")


def test_an_endpoint_zenoh_refuses_is_one_line_and_exit_2():
    """In a process of its own: the router sets this process's signal handlers."""
    r = subprocess.run(
        [sys.executable, "-m", "hilo.cli", "router", "--listen", "bogus"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and r.stdout == "" and "Traceback" not in r.stderr
    assert (
        r.stderr.startswith("hilo router: cannot open a router on bogus: ")
        and len(r.stderr.splitlines()) == 1
    )


@pytest.mark.parametrize("endpoint", ["tcp/127.0.0.1:99999", "foo/127.0.0.1:7447", "tcp/127.0.0.1"])
def test_an_endpoint_zenoh_refuses_only_when_opening_is_exit_2_too(endpoint):
    """Zenoh reads these as endpoints and refuses them only when it opens the session: a port out of
    range, an unknown protocol, no port. Taken for a port in use, they were restarted for ever."""
    r = subprocess.run(
        [sys.executable, "-m", "hilo.cli", "router", "--listen", endpoint],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "cannot open a router on" in r.stderr and "Traceback" not in r.stderr


def test_a_port_in_use_is_exit_1_which_the_launcher_restarts():
    """A router that cannot bind is no usage error: exit 2 would mark it failed for good in `hilo
    launch`, and the port may come free."""
    import socket

    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        r = subprocess.run(
            [sys.executable, "-m", "hilo.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert r.returncode == 1 and "cannot open a router on" in r.stderr and "Traceback" not in r.stderr


def test_eval_tracking_walking_without_a_folder_reads_the_shared_trials(shared_data, monkeypatch):
    """`--walking` alone (the documented default) had become the folder "." (argparse ran its const
    through the folder check)."""
    from hilo.sensing import eval_tracking

    seen = []
    monkeypatch.setattr(eval_tracking, "eval_walking", lambda root, *a, **k: seen.append(root) or 1 / 0)
    with pytest.raises(ZeroDivisionError):
        eval_tracking.main(["--walking", "--trial", "Walk1"])
    assert seen == [shared_data / "walking"]


def test_an_internal_error_keeps_its_traceback(monkeypatch):
    """Only bad input is exit 2: a bug inside a command still raises."""
    from hilo.evaluation import squat

    def broken(*a, **k):
        raise ValueError("a bug")

    monkeypatch.setattr(squat, "run", broken)
    with pytest.raises(ValueError, match="a bug"):
        cli.main(["eval", "squat", "--iterations", "1"])
