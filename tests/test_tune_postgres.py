"""``cmg-gym tune`` against a real PostgreSQL server: two workers as separate processes on
one study, one killed mid-trial.

The test starts its own server (Debian's ``postgresql`` package: ``initdb`` and
``pg_ctl`` on a fresh data directory, listening on loopback only) and stops it at the
end. Where PostgreSQL is not installed the test is skipped, except in CI (``CI`` set),
where that is a failure.
"""

from __future__ import annotations

import glob
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import optuna
import pytest
import yaml

from tests.test_tune import SPACE, TINY

BIN = Path(sys.executable).parent
TRIALS = 4


def _pg_bin() -> Path | None:
    found = shutil.which("initdb")
    if found:
        return Path(found).resolve().parent
    versions = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    return Path(versions[-1]).parent if versions else None


@pytest.fixture(scope="module")
def postgres():
    """A PostgreSQL server on 127.0.0.1 (a free port) with an empty database
    ``cmg_tune``; its URL. As root the server runs as the ``postgres`` user (PostgreSQL
    refuses to run as root)."""
    pg = _pg_bin()
    if pg is None:
        if os.environ.get("CI"):
            pytest.fail("PostgreSQL (initdb, pg_ctl) is not installed: apt-get install postgresql")
        pytest.skip("PostgreSQL is not installed (apt-get install postgresql)")
    as_user: list[str] = []
    root = Path(tempfile.mkdtemp(prefix="cmg-pg-"))
    if os.geteuid() == 0:
        as_user = ["runuser", "-u", "postgres", "--"]
        shutil.chown(root, "postgres")
    data = root / "data"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]

    def pg_run(*argv: str) -> None:
        subprocess.run([*as_user, *argv], check=True, capture_output=True, timeout=120)

    pg_run(str(pg / "initdb"), "-D", str(data), "-U", "cmg", "-A", "trust", "--no-sync")
    options = f"-p {port} -k {root} -c listen_addresses=127.0.0.1 -c fsync=off"
    pg_run(
        str(pg / "pg_ctl"), "-D", str(data), "-o", options, "-l", str(root / "log"), "-w", "start"
    )
    try:
        pg_run(str(pg / "createdb"), "-h", "127.0.0.1", "-p", str(port), "-U", "cmg", "cmg_tune")
        yield f"postgresql://cmg@127.0.0.1:{port}/cmg_tune"
    finally:
        pg_run(str(pg / "pg_ctl"), "-D", str(data), "-m", "immediate", "stop")
        shutil.rmtree(root, ignore_errors=True)


def _worker(files: dict[str, Path], url: str, out: Path) -> subprocess.Popen:
    argv = [str(BIN / "cmg-gym"), "tune", "--algo", "ppo", "--config", str(files["config"]),
            "--space", str(files["space"]), "--trials", str(TRIALS), "--timesteps", "1024",
            "--eval-every", "512", "--eval-episodes", "2", "--storage", url, "--study-name",
            "pg", "--out", str(out), "--sampler", "random", "--pruner", "none",
            "--heartbeat-s", "1", "--grace-period-s", "4"]  # fmt: skip
    log = (out.parent / f"{out.name}.log").open("w")
    return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, text=True)


def _wait_for_heartbeat(url: str, number: int, deadline: float) -> None:
    """Until trial ``number`` of the database's one study has a heartbeat row."""
    import sqlalchemy

    engine = sqlalchemy.create_engine(url)
    query = sqlalchemy.text(
        "SELECT count(*) FROM trial_heartbeats h JOIN trials t ON t.trial_id = h.trial_id "
        "WHERE t.number = :n"
    )
    try:
        while True:
            with engine.connect() as conn:
                if conn.execute(query, {"n": number}).scalar():
                    return
            assert time.monotonic() < deadline, f"trial {number}: no heartbeat recorded"
            time.sleep(0.2)
    finally:
        engine.dispose()


def test_two_workers_share_a_study_and_a_killed_trial_runs_again(postgres, tmp_path):
    files = {"config": tmp_path / "tiny.yml", "space": tmp_path / "space.yml"}
    files["config"].write_text(yaml.safe_dump({"CMGSlew-v0": TINY}))
    files["space"].write_text(yaml.safe_dump(SPACE))
    a_out, b_out = tmp_path / "a", tmp_path / "b"
    a = _worker(files, postgres, a_out)
    # Kill worker a in its first trial (its config written, the trial running in the DB).
    deadline = time.monotonic() + 300
    while not list(a_out.glob("trial_*/config.yml")):
        assert a.poll() is None and time.monotonic() < deadline, (tmp_path / "a.log").read_text()
        time.sleep(0.2)
    killed = int(next(a_out.glob("trial_*")).name.split("_")[1])
    # Kill it once its heartbeat is in the database: a trial without one is never stale
    # (Optuna fails only trials whose heartbeat stopped), and on a loaded machine the
    # heartbeat thread can lag the trial's first files by more than a second.
    _wait_for_heartbeat(postgres, killed, deadline)
    a.send_signal(signal.SIGKILL)
    a.wait()
    # Worker b joins once the killed trial's grace period (4 s) is over: Optuna fails a
    # stale trial when a worker starts a trial, and a worker started beside a would, on
    # an idle machine, finish the study's trials before the grace period ends.
    time.sleep(5.0)
    b = _worker(files, postgres, b_out)
    assert b.wait(timeout=600) == 0, (tmp_path / "b.log").read_text()

    study = optuna.load_study(study_name="pg", storage=postgres)
    trials = {t.number: t for t in study.trials}
    state = optuna.trial.TrialState
    complete = [t for t in trials.values() if t.state == state.COMPLETE]
    # The study reaches its trial count; the killed trial failed (its heartbeat stopped)
    # and ran again, with the same hyperparameters, as a trial of its own.
    assert len(complete) == TRIALS
    assert trials[killed].state == state.FAIL
    assert [t.number for t in trials.values() if t.state == state.FAIL] == [killed]
    (retry,) = [t for t in complete if t.system_attrs.get("failed_trial") == killed]
    assert retry.params == trials[killed].params
    # No trial ran twice: each number's runs are in one worker's directory, once.
    ran = [(int(p.name.split("_")[1]), w) for w in (a_out, b_out) for p in w.glob("trial_*")]
    assert sorted(n for n, _ in ran) == sorted(trials)
    for t in complete:
        assert dict(ran)[t.number] == b_out
        assert json.loads((b_out / f"trial_{t.number}" / "seed_0" / "run.json").read_text())
    b_lines = (tmp_path / "b.log").read_text().splitlines()
    for t in complete:
        assert sum(line.startswith(f"trial {t.number}: ") for line in b_lines) == 1
    # best.yml is the database's best trial.
    best = study.best_trial
    text = (b_out / "best.yml").read_text()
    assert f"# Best trial ({best.number}) of study 'pg'" in text
    assert yaml.safe_load(text)["CMGSlew-v0"] == {
        **best.user_attrs["config"],
        "n_timesteps": TINY["n_timesteps"],
    }
