"""Issue 8, item 7: ``--resume`` checks a checkpoint before unpickling it.

Checkpoints carry a header with the HMAC-SHA256 of the payload under a per-user key
(docs/tuning.md); anything else (a plain pickle, another user's or machine's checkpoint,
an altered file) is refused before ``dill`` sees it. Before: ``dill.load`` ran first, so a
checkpoint from elsewhere ran its code.
"""

from __future__ import annotations

import json
import pickle

import pytest

from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.tuning import problems as pr
from hydraulic_ftc.tuning.ga import GaOptions, load_checkpoint, run_ga
from issue8_helpers import refused, run


class _Payload:
    """Unpickling this writes a marker file: proof that code ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture
def key(tmp_path, monkeypatch):
    k = tmp_path / "mykey"
    monkeypatch.setenv("HFTC_CHECKPOINT_KEY", str(k))
    return k


def _checkpoint(tmp_path, generations=3):
    ck = tmp_path / "ga" / "checkpoint.pkl"
    run_ga(pr.AnalyticProblem(), GaOptions(generations=generations, population=6, seed=1),
           checkpoint=ck)
    return ck


def test_a_plain_pickle_is_not_unpickled(tmp_path, key):
    marker = tmp_path / "pwned"
    ck = tmp_path / "evil.pkl"
    ck.write_bytes(pickle.dumps({"version": 1, "x": _Payload(marker)}))
    with pytest.raises(ConfigError, match="not a hydraulic_ftc GA checkpoint"):
        load_checkpoint(ck)
    r = run("tune", "gains", "--resume", ck, "--workers", 1, "--out", tmp_path / "o")
    refused(r, "--resume", "not a hydraulic_ftc GA checkpoint")
    assert not marker.exists() and not (tmp_path / "o").exists()


def test_a_checkpoint_signed_elsewhere_or_altered_is_refused(tmp_path, key, monkeypatch):
    ck = _checkpoint(tmp_path)
    assert len(load_checkpoint(ck)["history"]) == 3  # this user's key: accepted
    data = ck.read_bytes()
    # another user's / machine's key
    monkeypatch.setenv("HFTC_CHECKPOINT_KEY", str(tmp_path / "other_key"))
    with pytest.raises(ConfigError, match="signature does not match"):
        load_checkpoint(ck)
    r = run("tune", "gains", "--resume", ck, "--generations", 5, "--workers", 1,
            "--out", tmp_path / "o")
    refused(r, "signature does not match")
    monkeypatch.setenv("HFTC_CHECKPOINT_KEY", str(key))
    # a payload swapped for code, header kept
    marker = tmp_path / "pwned"
    head, _, _ = data.partition(b"\n")
    header_line = data[len(head) + 1:].split(b"\n", 1)[0]
    evil = pickle.dumps(_Payload(marker))
    hdr = json.loads(header_line)
    hdr["payload_bytes"] = len(evil)
    ck.write_bytes(head + b"\n" + json.dumps(hdr).encode() + b"\n" + evil)
    with pytest.raises(ConfigError, match="signature does not match"):
        load_checkpoint(ck)
    assert not marker.exists()
    ck.write_bytes(data[:-10])  # truncated
    with pytest.raises(ConfigError, match="truncated or damaged"):
        load_checkpoint(ck)


def test_resume_with_fewer_generations_than_done_is_refused(tmp_path, key):
    ck = _checkpoint(tmp_path, generations=3)
    with pytest.raises(ConfigError, match="fewer than the 3 generations"):
        run_ga(None, GaOptions(generations=2), resume=ck)
    out = tmp_path / "o"
    r = run("tune", "gains", "--resume", ck, "--generations", 2, "--workers", 1, "--out", out)
    refused(r, "--generations 2 is fewer than the 3")
    assert not out.exists()
    # as many as done: nothing to run, but the results come with their checkpoint
    res = run_ga(None, GaOptions(generations=3), resume=ck, checkpoint=out / "checkpoint.pkl")
    assert len(res.history) == 3
    assert len(load_checkpoint(out / "checkpoint.pkl")["history"]) == 3
