"""The command interface: state machine over the JSON API, validation, token, monitor frames."""

import pytest
from fastapi.testclient import TestClient

from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.rig.commands import Runtime
from hydraulic_ftc.rig.controller import ControllerChoice
from hydraulic_ftc.rig.loop import FreeClock, SyncBackend
from hydraulic_ftc.rig.server import CommandServer, make_app
from hydraulic_ftc.rig.settings import RigSettings
from hydraulic_ftc.rig.virtual_bench import VirtualPlant


@pytest.fixture(scope="module")
def rt():
    from hydraulic_ftc.config import load_bench

    b = load_bench()
    r = Runtime(b, ControllerChoice(scenario="nominal", duration_s=2.0),
                RigSettings.model_validate({"timing": {"fifo_priority": None}}),
                backend=SyncBackend(VirtualPlant(b, seed=1)), clock=FreeClock(),
                recorder_keep=True)
    r.loop.run(max_samples=20)  # measurements in
    return r


def test_state_machine_over_http(rt):
    c = TestClient(make_app(rt))
    s = c.get("/status").json()
    assert s["mode"] == "idle" and s["latch_reason"] == "none"
    assert s["measurements"]["ps_meas"] == pytest.approx(180e5, rel=0.02)
    r = c.post("/command/start")
    assert r.status_code == 409 and "needs armed" in r.json()["detail"]
    assert c.post("/command/arm").json()["mode"] == "armed"
    assert c.post("/command/start").json()["mode"] == "running"
    r = c.post("/presets", json={"gains": "ga"})
    assert r.status_code == 409  # not while running
    assert c.post("/command/reset").status_code == 409  # nothing latched
    assert c.post("/command/estop").json()["mode"] == "fault"
    assert c.get("/status").json()["latch_reason"] == "E-stop"
    assert c.post("/command/arm").status_code == 409
    assert c.post("/command/reset").json()["mode"] == "idle"
    assert c.post("/command/fly").status_code == 422


def test_presets_are_validated_by_the_cli_models(rt):
    c = TestClient(make_app(rt))
    p = c.get("/presets").json()
    assert "leakage" in p["scenarios"] and "ga" in p["gains"] and "sine" in p["trajectories"]
    r = c.post("/presets", json={"gains": "no_such_preset"})
    assert r.status_code == 422 and "no_such_preset" in r.json()["detail"]
    r = c.post("/presets", json={"gainz": "ga"})
    assert r.status_code == 422  # unknown field
    r = c.post("/trajectory", json={"trajectory": "pulse", "duration_s": 3.0})
    assert r.status_code == 422 and "too short" in r.json()["detail"]
    r = c.post("/trajectory", json={"trajectory": "pulse", "duration_s": 10.0})
    assert r.status_code == 200 and r.json()["choice"]["trajectory"] == "pulse"
    assert rt.controller.meta["trajectory"] == "pulse"


def test_monitor_stream(rt):
    c = TestClient(make_app(rt))
    with c.websocket_connect("/monitor") as ws:
        frames = [ws.receive_json() for _ in range(3)]
    assert frames[0]["mode_name"] in ("idle", "armed", "fault")
    assert {"x_meas", "x_ref", "u_t_v", "latch", "theta1_hat"} <= set(frames[0])


def test_token_required_off_localhost(rt):
    with pytest.raises(ConfigError, match="token"):
        CommandServer(rt, host="0.0.0.0", port=0)
    c = TestClient(make_app(rt, token="s3cret"))
    assert c.get("/status").status_code == 401
    assert c.get("/status", headers={"Authorization": "Bearer s3cret"}).status_code == 200
    with c.websocket_connect("/monitor?token=s3cret") as ws:
        assert "mode_name" in ws.receive_json()


def test_both_monitor_streams_carry_one_column_set(rt):
    """Issue 21, "one monitor-stream definition": the runtime's /monitor frame and the
    panel's /panel/monitor batch carry the same columns (rig.columns.MONITOR_COLUMNS), a
    superset of what each sent before (the runtime's lacked theta4..7, x, pt and the
    emulated load; the panel's lacked v_meas)."""
    from types import SimpleNamespace

    from hydraulic_ftc.panel.api import MonitorStream
    from hydraulic_ftc.rig.columns import MONITOR_COLUMNS

    frame = rt.monitor_frame()
    batch = MonitorStream(SimpleNamespace(rt=rt, truth=None, bench_status={})).next_batch()
    assert batch["n"] >= 1
    for keys in (frame, batch):
        assert set(MONITOR_COLUMNS) <= set(keys)
        assert {"v_meas", "theta6_hat", "pt_meas", "m_emu", "x"} <= set(keys)
    assert 0 <= frame["seq"] - batch["seq"][-1] < 10  # the newest (every 10th) sample
    assert set(frame) - set(MONITOR_COLUMNS) == {"mode_name", "latch"}
