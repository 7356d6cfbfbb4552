"""The panel's server side (issue 11) without a browser: a runtime on the in-process
``SyncBackend`` (the virtual plant stepped by the loop), the runtime's app with the panel
attached, driven through FastAPI's TestClient. The browser path is tests/test_panel_browser.py.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from hydraulic_ftc.config import load_bench
from hydraulic_ftc.panel.api import PanelContext, append_events_to_tdms, attach
from hydraulic_ftc.rig import protocol as pr
from hydraulic_ftc.rig.commands import Runtime
from hydraulic_ftc.rig.controller import ControllerChoice
from hydraulic_ftc.rig.loop import SyncBackend
from hydraulic_ftc.rig.server import make_app
from hydraulic_ftc.rig.settings import Limits, RigSettings
from hydraulic_ftc.rig.virtual_bench import VirtualPlant

A = {"X-Hftc-Client": "client-A"}
B = {"X-Hftc-Client": "client-B"}


class FakeBench:
    """Answers the virtual bench's CONTROL messages (fault / clear / status) over UDP with the
    protocol's own pack/unpack, and remembers what it was asked."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.addr = self.sock.getsockname()
        self.requests: list[dict] = []
        self.faults = {"internal_leak_mm2": 0.0, "supply_pressure_bar": 180.0}
        self.stop = False
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self):
        while not self.stop:
            try:
                data, addr = self.sock.recvfrom(pr.HEADER_SIZE + pr.MAX_CONTROL_BYTES)
            except TimeoutError:
                continue
            msg = pr.unpack(data)
            req = msg.fields["payload"]
            self.requests.append(req)
            if req["op"] == "fault":
                self.faults.update(req["set"])
            reply = {"ok": True, "op": req["op"], "faults": dict(self.faults)}
            self.sock.sendto(pr.pack(pr.KIND_REPLY, msg.seq, 0, payload=reply), addr)


@pytest.fixture(scope="module")
def panel(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec")
    bench = load_bench()
    # generous latch thresholds: this loop shares two loaded cores with the test client
    settings = RigSettings(limits=Limits(late_trip_ms=5000.0, late_window_max=1000,
                                         lost_periods_max=5000, command_limit_samples=1000))
    rt = Runtime(bench, ControllerChoice(trajectory="sine", duration_s=10.0), settings,
                 record_dir=root / "s1", backend=SyncBackend(VirtualPlant(bench, seed=0)))
    fake = FakeBench()
    ctx = PanelContext(rt=rt, record_root=root, session_dir=root / "s1",
                       bench_addr=fake.addr, plant_bench=bench)
    ctx.bench_status = {"faults": dict(fake.faults)}  # what the status poll would keep fresh
    client = TestClient(attach(make_app(rt), ctx))
    th = threading.Thread(target=rt.run, kwargs={"handle_signals": False}, daemon=True)
    th.start()
    end = time.monotonic() + 120
    while rt.loop.k < 300 and time.monotonic() < end:
        time.sleep(0.05)
    assert rt.loop.k >= 300, "the loop did not start"
    yield {"rt": rt, "ctx": ctx, "client": client, "fake": fake, "root": root}
    rt.loop.stop_loop()
    th.join(timeout=30)
    fake.stop = True


def _wait(cond, timeout=60.0):
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("condition not reached")
        time.sleep(0.02)


def test_one_client_controls_the_others_watch(panel):
    c = panel["client"]
    assert c.post("/panel/api/lease", headers=A, json={"label": "A"}).json()["you"] is True
    r = c.post("/panel/api/lease", headers=B, json={"label": "B"})
    assert r.status_code == 423
    for path in ("/command/arm", "/presets", "/trajectory", "/panel/api/faults",
                 "/panel/api/gains"):
        r = c.post(path, headers=B, json={})
        assert r.status_code == 423, path
        assert "A holds the control lease" in r.json()["detail"]
    assert c.post("/command/arm", json={}).status_code == 423  # a script without an id, too
    assert c.get("/status", headers=B).status_code == 200  # watching is allowed
    assert c.get("/panel/api/lease", headers=B).json() == {"holder": "A", "you": False,
                                                           "lease_s": 10.0}
    # released: B may take it; then A again for the rest of the module
    c.delete("/panel/api/lease", headers=A)
    assert c.post("/panel/api/lease", headers=B, json={}).status_code == 200
    c.delete("/panel/api/lease", headers=B)
    assert c.post("/panel/api/lease", headers=A, json={"label": "A"}).status_code == 200


def test_lease_lapses_when_not_renewed():
    from hydraulic_ftc.panel.api import Lease

    lease = Lease(lease_s=0.05)
    assert lease.acquire("a") and not lease.acquire("b")
    time.sleep(0.1)
    assert lease.acquire("b") and lease.current() == "b"
    assert lease.allows("b") and not lease.allows("a")


def test_token_required_for_api_stream_and_runtime_commands(panel):
    rt, ctx = panel["rt"], panel["ctx"]
    import dataclasses

    ctx2 = dataclasses.replace(ctx, token="s3cret", events=ctx.events)
    c = TestClient(attach(make_app(rt, token="s3cret"), ctx2))
    assert c.get("/panel/api/state").status_code == 401
    assert c.get("/panel/api/state", headers={"Authorization": "Bearer s3cret"}).status_code == 200
    assert c.get("/panel/api/state?token=s3cret").status_code == 200
    assert c.get("/panel/api/state?token=wrong").status_code == 401
    assert c.get("/status").status_code == 401  # the runtime's own check
    assert c.get("/status", headers={"Authorization": "Bearer s3cret"}).status_code == 200
    assert c.get("/panel/").status_code == 200  # the static page carries no secret
    with pytest.raises(WebSocketDisconnect), c.websocket_connect("/panel/monitor") as ws:
        ws.receive_text()
    with c.websocket_connect("/panel/monitor?token=s3cret") as ws:
        assert json.loads(ws.receive_text())["n"] >= 1


@pytest.mark.parametrize("text,where", [
    ("t,y\n0,0\n1,0.01\n", "required column 'x' is missing"),
    ("t,x\n0.0,0.0\n0.5,abc\n1.0,0.01\n", "column 'x', data row 2 (line 3) is not a number"),
    ("t,x\n0.0,0.0\n0.5,0.001\n0.4,0.002\n", "'t' is not strictly increasing at data row 3"),
])
def test_bad_csv_refused_with_the_cli_message(panel, tmp_path, monkeypatch, text, where):
    from hydraulic_ftc import trajectories as tr
    from hydraulic_ftc.errors import TrajectoryError

    c, rt = panel["client"], panel["rt"]
    before = rt.choice
    (tmp_path / "my_ref.csv").write_text(text)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(TrajectoryError) as cli:
        tr.from_csv("my_ref.csv")  # what `hftc simulate --trajectory my_ref.csv` reports
    r = c.post("/panel/api/trajectory/upload?name=my_ref.csv", headers=A, content=text)
    assert r.status_code == 422
    assert r.json()["detail"] == str(cli.value)
    assert where in r.json()["detail"]
    assert rt.choice == before  # nothing changed
    assert not list((panel["root"] / "s1" / "uploads").glob("*my_ref.csv"))


def test_good_csv_is_selected_and_kept_in_the_session(panel):
    c, rt = panel["client"], panel["rt"]
    t = np.linspace(0.0, 12.0, 121)
    text = "t,x\n" + "".join(f"{a},{0.01 * math.sin(a)}\n" for a in t)
    r = c.post("/panel/api/trajectory/upload?name=ok.csv", headers=A, content=text)
    assert r.status_code == 200, r.text
    assert rt.choice.trajectory.endswith("_ok.csv")
    assert rt.controller.ref.shape[0] == 12001  # 12 s at 1 kHz, resampled by from_csv
    assert len(list((panel["root"] / "s1" / "uploads").glob("*_ok.csv"))) == 1


def test_gains_edited_with_the_toml_validation(panel):
    from hydraulic_ftc.config.iarc import load_gains

    c, rt = panel["client"], panel["rt"]
    g = c.get("/panel/api/gains").json()
    assert g["values"] == load_gains(rt.choice.gains).model_dump(exclude={"name", "source"})
    assert "position gain" in g["fields"]["k1_1_s"]["description"]
    bad = dict(g["values"], k1_1_s=-1.0)
    r = c.post("/panel/api/gains", headers=A, json={"values": bad})
    assert r.status_code == 422 and "k1_1_s" in r.json()["detail"]
    r = c.post("/panel/api/gains", headers=A, json={"values": dict(g["values"], eps2="abc")})
    assert r.status_code == 422 and "eps2" in r.json()["detail"]
    r = c.post("/panel/api/gains", headers=A, json={"values": dict(g["values"], typo=1.0)})
    assert r.status_code == 422 and "typo" in r.json()["detail"]
    assert not rt.choice.gains.endswith(".toml")  # refused edits leave the preset
    new = dict(g["values"], k1_1_s=2 * g["values"]["k1_1_s"])
    r = c.post("/panel/api/gains", headers=A, json={"values": new})
    assert r.status_code == 200, r.text
    assert rt.choice.gains.endswith(".toml")
    assert load_gains(rt.choice.gains).k1_1_s == pytest.approx(new["k1_1_s"])
    assert c.get("/panel/api/gains").json()["values"]["k1_1_s"] == new["k1_1_s"]


def test_fault_injection_validated_sent_and_logged(panel):
    c, rt, fake, ctx = panel["client"], panel["rt"], panel["fake"], panel["ctx"]
    r = c.post("/panel/api/faults", headers=A, json={"set": {"internal_leak_mm2": 150.0}})
    assert r.status_code == 422 and "internal_leak_mm2" in r.json()["detail"]
    r = c.post("/panel/api/faults", headers=A, json={"set": {"leak": 1.0}})
    assert r.status_code == 422 and "leak" in r.json()["detail"]
    assert fake.requests == []  # refused before anything reached the bench
    k0 = rt.loop.k
    r = c.post("/panel/api/faults", headers=A, json={"set": {"internal_leak_mm2": 2.0}})
    assert r.status_code == 200, r.text
    assert fake.requests[-1] == {"op": "fault", "set": {"internal_leak_mm2": 2.0}}
    ev = r.json()["event"]
    assert ev["kind"] == "fault" and ev["set"] == {"internal_leak_mm2": 2.0}
    assert k0 <= ev["seq"] <= rt.loop.k and ev["t_s"] == pytest.approx(ev["seq"] * rt.loop.dt)
    assert ctx.bench_status["faults"]["internal_leak_mm2"] == 2.0
    lines = (panel["root"] / "s1" / "events.jsonl").read_text().splitlines()
    assert json.loads(lines[-1])["set"] == {"internal_leak_mm2": 2.0}
    assert c.post("/panel/api/faults/clear", headers=A).status_code == 200
    assert fake.requests[-1] == {"op": "clear"}
    assert rt.loop.mode == "idle"
    assert c.post("/panel/api/bench/reset_plant", headers=A).status_code == 200
    assert fake.requests[-1] == {"op": "reset_plant"}
    assert c.post("/panel/api/bench/reset_plant", headers=B).status_code == 423


def test_run_monitor_estop_from_a_watcher_and_reset(panel):
    c, rt = panel["client"], panel["rt"]
    assert c.post("/command/arm", headers=A).json()["mode"] == "armed"
    assert c.post("/command/start", headers=A).json()["mode"] == "running"
    _wait(lambda: rt.loop.mode == "running" and rt.loop.status()["trajectory_time_s"] > 0.2)
    r = c.post("/panel/api/gains", headers=A, json={"values": {}})
    assert r.status_code == 409 and "not allowed in mode running" in r.json()["detail"]
    with c.websocket_connect("/panel/monitor") as ws:
        frames = [json.loads(ws.receive_text()) for _ in range(6)]
    seq = np.concatenate([f["seq"] for f in frames])
    assert np.all(np.diff(seq) == 10)  # every 10th 1 kHz sample: 100 Hz, none skipped
    last = frames[-1]
    assert {"x_meas", "x_ref", "p1_meas", "p4_meas", "u_t_v", "u_l_v", "theta6_hat",
            "theta7_hat", "error", "theta_true"} <= set(last)
    assert len(last["theta_true"]) == 7 and len(last["theta_true"][5]) == last["n"]
    assert last["mode"][-1] == 2 and last["error"][-1] is not None
    # a watcher (no lease) may press the E-stop
    assert c.post("/command/estop", headers=B).status_code == 200
    _wait(lambda: rt.loop.mode == "fault")
    with c.websocket_connect("/panel/monitor") as ws:
        f = [json.loads(ws.receive_text()) for _ in range(3)][-1]  # rows after the latch
    assert f["mode"][-1] == 4 and f["u_t_v"][-1] == 0.0 and f["u_l_v"][-1] == 0.0
    assert f["latch"] == "E-stop"
    st = c.get("/panel/api/state").json()
    assert st["latch_history"][-1]["reason"] == "E-stop"
    assert c.post("/command/reset", headers=B).status_code == 423  # reset is the controller's
    assert c.post("/command/reset", headers=A).json()["mode"] == "idle"
    names = [e.get("name") for e in c.get("/panel/api/events").json()["events"]
             if e["kind"] == "command"]
    assert names[-4:] == ["arm", "start", "estop", "reset"]


def test_loop_timing_histogram_counts_the_window(panel):
    _wait(lambda: panel["rt"].loop.k > 2500)
    t = panel["client"].get("/panel/api/timing?seconds=2").json()
    n = round(t["window_s"] / panel["rt"].loop.dt)
    assert n == 2000
    h = t["period_hist"]
    assert sum(h["counts"]) + h["over_3ms"] == n - 1  # one period between two samples
    assert 0 <= t["deadline_misses"] <= n
    assert t["period_ms"]["p50"] > 0 and t["compute_us"]["max"] > 0


def test_recordings_list_download_and_figure(panel):
    from hydraulic_ftc.panel.api import list_recordings

    c = panel["client"]
    _wait(lambda: panel["rt"].recorder.rows_written > 2000)
    recs = c.get("/panel/api/recordings").json()["recordings"]
    assert [r["name"] for r in recs] == ["s1"] and recs[0]["active"]
    assert list_recordings(panel["ctx"]) == recs
    r = c.get("/panel/api/recordings/s1/tdms")
    assert r.status_code == 200 and len(r.content) > 10_000
    from nptdms import TdmsFile

    snap = panel["root"] / "snapshot.tdms"
    snap.write_bytes(r.content)  # a snapshot of the file being written reads back whole
    f = TdmsFile.read(str(snap))
    seq = f["system"]["seq"][:]
    assert len(seq) >= 2000 and np.all(np.diff(seq) == 1)
    r = c.get("/panel/api/recordings/s1/parquet")
    assert r.status_code == 409 and "footer" in r.json()["detail"]
    assert c.get("/panel/api/recordings/s1/events").status_code == 200
    fig = c.get("/panel/api/recordings/s1/figure").json()
    assert len(fig["data"]) == 11 and fig["layout"]["title"]["text"] == "recording s1"
    assert c.get("/panel/api/recordings/nope/tdms").status_code == 404
    assert c.get("/panel/api/recordings/s1/secret").status_code == 404
    assert c.get("/panel/api/recordings/..%2F..%2Fetc/tdms").status_code == 404


def test_true_leakage_flows_follow_the_orifice_equation():
    """theta6 = Q_LeakInt + Q_LeakExt1 - valve leakage into chamber 1 (7.2), with the leak
    orifices of (5.9)-(5.10), Q = C_d A sqrt(2 dp / rho), C_d = 0.6 and rho = 870 kg/m3 of
    the bench file; theta1 = moving mass + emulated + added mass (7.1)."""
    from hydraulic_ftc.config.derived import plant_params
    from hydraulic_ftc.panel.truth import Truth
    from hydraulic_ftc.physics import indices as ix

    bench = load_bench()
    p = plant_params(bench)
    from hydraulic_ftc.config.derived import constant_schedule_row

    pt = constant_schedule_row(bench)[ix.S_PT]  # the bench file's tank pressure
    p1, p2, ps = 90e5, 60e5, 180e5
    rows = {"p1_meas": np.array([p1]), "p2_meas": np.array([p2]), "ps_meas": np.array([ps]),
            "pt_meas": np.array([pt]), "m_emu": np.array([6500.0]), "b_emu": np.zeros(1),
            "fc_emu": np.zeros(1)}
    th = Truth(bench).theta(rows, {"internal_leak_mm2": 2.0, "external_leak_1_mm2": 0.5,
                                   "added_mass_kg": 100.0})[0]
    q = lambda a_mm2, dp: 0.6 * a_mm2 * 1e-6 * math.sqrt(2.0 * dp / 870.0)  # noqa: E731
    qv1 = p[ix.KLEAK_T] * (ps + pt - 2 * p1)
    # rel 1e-3: the model's square root is regularised below a laminar transition drop
    assert th[5] == pytest.approx(q(2.0, p1 - p2) + q(0.5, p1 - pt) - qv1, rel=1e-3)
    qv2 = p[ix.KLEAK_T] * (ps + pt - 2 * p2)
    assert th[6] == pytest.approx(q(2.0, p1 - p2) + qv2, rel=1e-3)
    assert th[0] == pytest.approx(bench.mechanics.moving_mass_kg + 6500.0 + 100.0)


def test_events_end_up_in_the_tdms_file(tmp_path):
    from nptdms import ChannelObject, TdmsFile, TdmsWriter

    path = tmp_path / "recording.tdms"
    with TdmsWriter(str(path)) as w:
        w.write_segment([ChannelObject("system", "seq", np.arange(5.0))])
    append_events_to_tdms(path, [
        {"seq": 3, "t_s": 0.003, "kind": "fault", "set": {"air_ratio": 0.01}},
        {"seq": 4, "t_s": 0.004, "kind": "command", "name": "estop"}])
    f = TdmsFile.read(str(path))
    assert list(f["system"]["seq"][:]) == [0, 1, 2, 3, 4]
    assert list(f["events"]["kind"][:]) == ["fault", "command"]
    assert list(f["events"]["t"][:]) == [0.003, 0.004]
    assert json.loads(f["events"]["detail"][0])["set"] == {"air_ratio": 0.01}


def test_serve_refuses_another_interface_without_a_token(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from hydraulic_ftc.cli import app

    monkeypatch.delenv("HFTC_RIG_TOKEN", raising=False)
    r = CliRunner().invoke(app, ["rig", "serve", "--host", "0.0.0.0", "--record-root",
                                 str(tmp_path / "rec")])
    assert r.exit_code == 2
    assert "needs a token" in r.output
    assert not (tmp_path / "rec").exists()  # nothing started, nothing written
