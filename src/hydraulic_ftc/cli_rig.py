"""``hftc rig``: the real-time runtime (run, serve), the virtual bench process, bench control."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Annotated

import typer

from hydraulic_ftc.cli_common import fail
from hydraulic_ftc.config.defaults import DEFAULT_ESTIMATOR
from hydraulic_ftc.config.units import MM
from hydraulic_ftc.errors import ConfigError, HftcError
from hydraulic_ftc.rig.modes import Mode
from hydraulic_ftc.rig.options import check_number, check_port, check_seed

rig = typer.Typer(no_args_is_help=True, add_completion=False,
                  help="Real-time runtime at 1 kHz against a (virtual) bench (thesis app. E).")

BenchOpt = Annotated[Path | None, typer.Option(help="the controller's bench TOML (default AAU)")]
PlantOpt = Annotated[Path | None, typer.Option(
    help="virtual bench: the plant's own bench TOML (default: --bench)")]
SettingsOpt = Annotated[Path | None, typer.Option(help="runtime settings TOML (limits, timing)")]


def _hostport(s: str, name: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    try:
        return host or "127.0.0.1", int(port)
    except ValueError:
        raise ConfigError(f"{name}: expected HOST:PORT, got {s!r}") from None


def _settings(path, bench_port, listen_port, no_noise, bench_host=None, spawn=False,
              max_record_mb=None):
    from hydraulic_ftc.rig.settings import Link, load_settings

    check_port(bench_port, "--bench-port")
    check_port(listen_port, "--listen-port")
    check_number(max_record_mb, "--max-record-mb", strict=True)
    st = load_settings(path)
    if spawn:  # a bench of our own: private ports, unless given (another run may hold them)
        if bench_port is None and st.link.bench_port == Link().bench_port:
            bench_port = free_udp_port()
        if listen_port is None and st.link.listen_port == Link().listen_port:
            listen_port = free_udp_port()
    link = st.link.model_copy(update={k: v for k, v in (
        ("bench_port", bench_port), ("listen_port", listen_port),
        ("bench_host", bench_host)) if v is not None})
    upd = {"link": link}
    if max_record_mb is not None:
        upd["recording"] = st.recording.model_copy(update={"max_mb": float(max_record_mb)})
    if no_noise:  # a noise-free plant can hold a value exactly: no frozen-sensor check
        upd["limits"] = st.limits.model_copy(update={"frozen_samples": 0})
    from hydraulic_ftc.config.loader import validate_dict
    from hydraulic_ftc.rig.settings import RigSettings

    return validate_dict(RigSettings, {**st.model_dump(), **{k: v.model_dump()
                                                            for k, v in upd.items()}},
                         source="settings")


def _spawn_bench(plant: Path | None, bench: Path | None, st, seed: int, noise: bool,
                 logdir: Path | None) -> subprocess.Popen:
    cmd = [sys.executable, "-c", "from hydraulic_ftc.cli import app; app()", "rig",
           "virtual-bench",
           "--port", str(st.link.bench_port),
           "--peer", f"{st.link.listen_host}:{st.link.listen_port}", "--seed", str(seed)]
    if st.timing.fifo_priority is not None:  # just below the loop's
        cmd += ["--fifo-priority", str(max(1, st.timing.fifo_priority - 1))]
    if not noise:
        cmd.append("--no-noise")
    b = plant or bench
    if b is not None:
        cmd += ["--bench", str(b)]
    from hydraulic_ftc.rig.bench_process import spawn

    # with --parent: the bench dies with this process, SIGKILL included (PDEATHSIG)
    return spawn(cmd, None if logdir is None else logdir / "virtual_bench.log")


def _udp_free(host: str, port: int | None, option: str) -> None:
    """A UDP port given on the command line must be free here (say so, naming the option)."""
    if port is None:
        return
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, port))
    except OSError as e:
        raise ConfigError(f"{option}: UDP {host}:{port} is in use ({e.strerror}; another "
                          "run or bench?)") from None
    finally:
        s.close()


def _publish_bench(con, proc: subprocess.Popen, st, what: str) -> None:
    """Say where the spawned bench listens and publish it for ``hftc rig bench-control``."""
    from hydraulic_ftc.rig.bench_process import publish

    publish(proc, (st.link.bench_host, st.link.bench_port), what)
    con.print(f"virtual bench (pid {proc.pid}) control address "
              f"{st.link.bench_host}:{st.link.bench_port}; `hftc rig bench-control status` "
              "finds it", markup=False, highlight=False)


def _stop_bench(proc: subprocess.Popen | None, st) -> None:
    if proc is None:  # none spawned (or the settings did not even load)
        return
    from hydraulic_ftc.rig.bench_process import stop_bench

    stop_bench(proc, (st.link.bench_host, st.link.bench_port))


def _wait_bench(st, proc, timeout_s=60.0) -> dict:
    """Until the spawned bench answers (it compiles the plant on a cold cache first)."""
    from hydraulic_ftc.rig.bench_process import wait_bench

    return wait_bench(proc, (st.link.bench_host, st.link.bench_port), timeout_s)


def _build_runtime(bench, scenario, trajectory, duration, gains, estimator, ranges, load_mode,
                   force_controller, st, record):
    from hydraulic_ftc.rig.commands import Runtime
    from hydraulic_ftc.rig.controller import ControllerChoice

    choice = ControllerChoice(scenario=scenario, trajectory=trajectory, duration_s=duration,
                              gains=gains, estimator=estimator, ranges=ranges,
                              load_mode=load_mode, force_controller=force_controller)
    return Runtime(bench, choice, st, record_dir=record)


def _wait_steady(loop, window_s: float = 0.25, timeout_s: float = 10.0) -> bool:
    """Until a new measurement came in (nearly) every period of the last ``window_s``."""
    from hydraulic_ftc.rig.loop import MI_SEQ

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        s0, k0 = int(loop.minfo[MI_SEQ]), loop.k
        time.sleep(window_s)
        ds, dk = int(loop.minfo[MI_SEQ]) - s0, loop.k - k0
        if dk > 0 and ds >= 0.95 * dk:
            return True
    return False


def _scenario_playback(rt, st, scenario, load_mode):
    """On start: the virtual bench plays the scenario's plant-side faults (after the approach)."""
    from hydraulic_ftc.rig.virtual_bench import control

    def on_start(delay_s):
        req = {"op": "play", "scenario": scenario, "delay_s": delay_s,
               "duration_s": rt.choice.duration_s, "load_mode": load_mode}
        threading.Thread(target=lambda: control(req, (st.link.bench_host, st.link.bench_port)),
                         daemon=True).start()

    rt.loop.on_start = on_start


@rig.command("run")
def run(
    backend: Annotated[str, typer.Option(help="virtual (spawns the virtual bench) | udp "
                                              "(a bench already listening)")] = "virtual",
    scenario: Annotated[str, typer.Option(help="scenario name or TOML")] = "nominal",
    trajectory: Annotated[str | None, typer.Option(help="trajectory name or CSV "
                                                        "(default: the scenario's)")] = None,
    duration: Annotated[float | None, typer.Option(help="trajectory length [s]")] = None,
    record: Annotated[Path, typer.Option(help="output folder")] = Path("results/rig"),
    bench: BenchOpt = None,
    plant_bench: PlantOpt = None,
    settings: SettingsOpt = None,
    gains: Annotated[str, typer.Option(help="IARC gains preset or TOML")] = "robust",
    estimator: Annotated[str, typer.Option(help="estimator preset or TOML")] = DEFAULT_ESTIMATOR,
    ranges: Annotated[str, typer.Option(help="parameter-range preset or TOML")] = "table_9_1",
    load_mode: Annotated[str | None, typer.Option(help="force_controller | ideal")] = None,
    force_controller: Annotated[str, typer.Option(help="thesis | aau_redesign | ...")] = "thesis",
    noise: Annotated[bool, typer.Option(help="virtual bench sensor noise")] = True,
    seed: Annotated[int | None, typer.Option(help="virtual bench noise seed (default: the "
                                                  "scenario's)")] = None,
    bench_host: Annotated[str | None, typer.Option(help="bench address (udp backend)")] = None,
    bench_port: Annotated[int | None, typer.Option(help="bench UDP port")] = None,
    listen_port: Annotated[int | None, typer.Option(help="runtime UDP port")] = None,
    after_latch_s: Annotated[float, typer.Option(help="keep running in the fault state "
                                                      "this long before exiting")] = 0.5,
    max_record_mb: Annotated[float | None, typer.Option(
        help="recording.tdms + .parquet at most [MB], then the run latches (\"recording "
             "limit\"); default: the settings' recording.max_mb (4000)")] = None,
) -> None:
    """Run one trajectory in real time, headless: arm, start (approach), track, stop.

    Writes RECORD/recording.tdms, RECORD/recording.parquet and RECORD/summary.json. Exit
    code 0 when the trajectory completed, 1 when the error latch tripped, 2 on bad input,
    128 + N after signal N (SIGINT, SIGTERM: the files are complete all the same).
    """
    from rich.console import Console

    from hydraulic_ftc.config.scenario import load_scenario
    from hydraulic_ftc.rig.commands import summary
    from hydraulic_ftc.rig.recorder import read_parquet

    con = Console(stderr=True)
    proc = None
    st = None
    rt = None
    folder = None
    try:
        if backend not in ("virtual", "udp"):
            raise ConfigError("backend: one of virtual, udp")
        check_seed(seed)
        check_number(after_latch_s, "--after-latch-s", hi=3600.0)
        check_number(duration, "--duration", strict=True)
        check_port(bench_port, "--bench-port")
        check_port(listen_port, "--listen-port")
        check_number(max_record_mb, "--max-record-mb", strict=True)
        folder = _record_folder(record, bench, plant_bench, settings, scenario, trajectory,
                                gains, estimator, ranges)  # checked before any work
        st = _settings(settings, bench_port, listen_port, not noise, bench_host,
                       spawn=backend == "virtual", max_record_mb=max_record_mb)
        sc = load_scenario(scenario)
        _udp_free(st.link.listen_host, listen_port, "--listen-port")
        if backend == "virtual":
            _udp_free(st.link.bench_host, bench_port, "--bench-port")
        # the runtime writes its files as it runs: listed as own now, the previous run's
        # removed (a killed run leaves its own recording marked incomplete, not a mix)
        folder.register(list(RIG_RUN_FILES), fresh=True)
        if backend == "virtual":
            proc = _spawn_bench(plant_bench, bench, st, sc.seed if seed is None else seed,
                                noise, record)
        con.print("building the controller (first run compiles) ...")
        rt = _build_runtime(bench, scenario, trajectory, duration, gains, estimator, ranges,
                            load_mode, force_controller, st, record)
        if backend == "virtual":
            _wait_bench(st, proc)
            _publish_bench(con, proc, st, "hftc rig run")
            _scenario_playback(rt, st, scenario, load_mode)
        state = {"started": False, "t_latch": None}

        def until(loop):
            if not state["started"]:
                return False
            if loop.mode == Mode.FAULT.label:
                if state["t_latch"] is None:
                    state["t_latch"] = loop.k
                return loop.k - state["t_latch"] > after_latch_s / loop.dt
            return loop.mode == Mode.ARMED.label

        def operator():  # the headless operator: arm, start, wait
            try:
                while rt.loop.k < 200:
                    time.sleep(0.01)
                _wait_steady(rt.loop)  # arm (the lost-datagram check) on a steady stream
                rt.command("arm")
                res = rt.command("start")
                con.print(f"started: approach {res['approach_s']:.1f} s, then "
                          f"{rt.controller.meta['trajectory']} "
                          f"{rt.controller.meta['duration_s']:.1f} s")
            except HftcError as e:
                con.print(f"[red]start refused:[/] {e}")
                rt.loop.stop_loop()
            finally:
                state["started"] = True

        threading.Thread(target=operator, daemon=True).start()
        info = rt.run(until=until)
        rt.close()
        rec = read_parquet(record / "recording.parquet")
        doc = summary(rec, rt, info)
        (record / "summary.json").write_text(json.dumps(doc, indent=2, default=str))
        folder.finish()
    except HftcError as e:
        if rt is not None:
            rt.close()
        _stop_bench(proc, st)
        _clean_failed(record)
        fail(str(e))
        return
    except BaseException:
        _stop_bench(proc, st)
        raise
    finally:
        if folder is not None:
            folder.release()
    _stop_bench(proc, st)
    _print_summary(doc, record)
    sig = doc["run"].get("signal")
    if sig:
        import signal as _signal

        raise typer.Exit(128 + int(getattr(_signal, sig)))
    if doc["latches"]:
        raise typer.Exit(1)


#: what ``hftc rig run`` writes into its --record folder (listed in its manifest)
RIG_RUN_FILES = ("recording.tdms", "recording.parquet", "summary.json", "virtual_bench.log")


def _record_folder(record: Path, *inputs):
    """The --record folder through :class:`hydraulic_ftc.outputs.OutputFolder`: new, empty
    or a previous ``rig run`` result, locked, never over one of the run's input files."""
    from hydraulic_ftc.outputs import OutputFolder

    files = [Path(i) for i in inputs if i is not None and Path(i).is_file()]
    return OutputFolder(record, "rig run", option="--record", inputs=files).acquire()


def _clean_failed(record: Path) -> None:
    """Bad input before the loop started: remove what this run left (the bench's log)."""
    if record.is_dir() and not (record / "recording.parquet").exists():
        log = record / "virtual_bench.log"
        if log.exists():
            log.unlink()
        try:
            record.rmdir()
        except OSError:
            pass


def _print_summary(doc: dict, record: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    t = Table(title=f"hftc rig run: {doc['final_mode']}, {doc['samples_run']} samples")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    tr = doc.get("tracking")
    if tr:
        t.add_row("RMS position error \\[mm]", f"{tr['rms_position_error_mm']:.3f}")
        t.add_row("max position error \\[mm]", f"{tr['max_position_error_mm']:.3f}")
        t.add_row("trajectory completed \\[s]", f"{tr['trajectory_completed_s']:.2f}")
    tm = doc["timing_us"]
    t.add_row("lateness p50 / p99 / p99.9 / max \\[us]",
              " / ".join(f"{tm['lateness'][k]:.0f}" for k in ("p50", "p99", "p99.9", "max")))
    t.add_row("compute p50 / p99 \\[us]",
              f"{tm['compute']['p50']:.0f} / {tm['compute']['p99']:.0f}")
    t.add_row("finished late", str(tm["finished_late"]))
    t.add_row("samples recorded / gaps",
              f"{doc['samples_recorded']} / {doc['sequence_gaps']}")
    t.add_row("latches", "; ".join(f"{x['reason']} at {x['t_s']:.3f} s" for x in doc["latches"])
              or "none")
    t.add_row("signal", str(doc["run"].get("signal")))
    con.print(t)
    for n in ("recording.tdms", "recording.parquet", "summary.json"):
        con.print(f"  wrote {record / n}")
    for note in (doc.get("realtime") or {}).get("notes", []):
        con.print(f"  [yellow]note:[/] {note}")


@rig.command("serve")
def serve(
    scenario: Annotated[str, typer.Option(help="initial scenario")] = "nominal",
    trajectory: Annotated[str | None, typer.Option(help="initial trajectory")] = None,
    duration: Annotated[float | None, typer.Option(help="trajectory length [s]")] = None,
    record: Annotated[Path, typer.Option(help="output folder")] = Path("results/rig_serve"),
    backend: Annotated[str, typer.Option(help="virtual | udp")] = "virtual",
    bench: BenchOpt = None,
    plant_bench: PlantOpt = None,
    settings: SettingsOpt = None,
    host: Annotated[str, typer.Option(help="command server interface")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="command server port")] = 8765,
    token: Annotated[str | None, typer.Option(help="required off localhost "
                                                   "(or HFTC_RIG_TOKEN)")] = None,
    noise: Annotated[bool, typer.Option(help="virtual bench sensor noise")] = True,
    bench_port: Annotated[int | None, typer.Option(help="bench UDP port")] = None,
    listen_port: Annotated[int | None, typer.Option(help="runtime UDP port")] = None,
) -> None:
    """Run the loop with the JSON/WebSocket command server (docs/rig.md) until Ctrl-C."""
    from rich.console import Console

    from hydraulic_ftc.config.scenario import load_scenario
    from hydraulic_ftc.rig.server import CommandServer

    con = Console(stderr=True)
    token = token or os.environ.get("HFTC_RIG_TOKEN")
    proc = st = rt = None
    try:
        if backend not in ("virtual", "udp"):
            raise ConfigError("backend: one of virtual, udp")
        st = _settings(settings, bench_port, listen_port, not noise,
                       spawn=backend == "virtual")
        sc = load_scenario(scenario)
        if backend == "virtual":
            proc = _spawn_bench(plant_bench, bench, st, sc.seed, noise, record)
        rt = _build_runtime(bench, scenario, trajectory, duration, "robust", DEFAULT_ESTIMATOR,
                            "table_9_1", None, "thesis", st, record)
        srv = CommandServer(rt, host, port, token)
        if backend == "virtual":
            _wait_bench(st, proc)
            _scenario_playback(rt, st, scenario, None)
        srv.start()
        con.print(f"command server on {srv.url} (GET /status, POST /command/arm, "
                  f"WS /monitor; every request needs the token); Ctrl-C stops", soft_wrap=True)
        rt.run()
        srv.stop()
        rt.close()
    except HftcError as e:
        if rt is not None:
            rt.close()
        _stop_bench(proc, st)
        fail(str(e))
        return
    _stop_bench(proc, st)
    con.print(f"recording in {record}")


@rig.command("virtual-bench")
def virtual_bench(
    bench: Annotated[Path | None, typer.Option(help="the plant's bench TOML (default AAU)")] = None,
    host: Annotated[str, typer.Option(help="interface to listen on")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="UDP port for commands")] = 47010,
    peer: Annotated[str, typer.Option(help="runtime HOST:PORT for measurements")] = (
        "127.0.0.1:47011"),
    seed: Annotated[int, typer.Option(help="sensor noise seed")] = 0,
    noise: Annotated[bool, typer.Option(help="sensor noise")] = True,
    x0_mm: Annotated[float, typer.Option(help="initial rod position [mm]")] = 0.0,
    watchdog_periods: Annotated[int, typer.Option(help="valves to 0 V after this many "
                                                       "periods without a command")] = 3,
    cpu: Annotated[int | None, typer.Option(help="pin to this CPU")] = None,
    fifo_priority: Annotated[int | None, typer.Option(help="SCHED_FIFO priority")] = None,
    spin_us: Annotated[float, typer.Option(help="busy wait before each deadline [us]")] = 150.0,
    parent: Annotated[int | None, typer.Option(
        help="exit when this process dies (set by the runtime that spawns it)",
        hidden=True)] = None,
) -> None:
    """The virtual bench process: the simulator's plant on its own 1 kHz clock over UDP."""
    if parent is not None:
        from hydraulic_ftc.rig.bench_process import die_with_parent

        die_with_parent(parent)
    from hydraulic_ftc.rig.virtual_bench import serve as serve_bench

    try:
        peer_hp = _hostport(peer, "peer")

        def ready(srv):
            print(f"virtual bench on udp://{host}:{port}, measurements to {peer}, "
                  f"{json.dumps(srv.realtime)}", flush=True)

        srv = serve_bench(bench, host, port, peer_hp, seed, noise, x0_mm * MM,
                          watchdog_periods, cpu, fifo_priority, spin_us, ready=ready)
    except HftcError as e:
        fail(str(e))
        return
    print(json.dumps({"ticks": srv.plant.ticks, "stalls": srv.stalls,
                      "skipped_periods": srv.skipped, "watchdog_trips": srv.watchdog_trips}),
          flush=True)


@rig.command("bench-control")
def bench_control(
    op: Annotated[str, typer.Argument(help="status | fault | clear | play | reset_plant | "
                                           "shutdown")],
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="fault NAME=VALUE (e.g. internal_leak_mm2=1.5)")] = None,
    scenario: Annotated[str | None, typer.Option(help="play: scenario name")] = None,
    address: Annotated[str | None, typer.Option(
        help="bench HOST:PORT (default: the bench the newest running `hftc rig run` / "
             "`rig serve` started, else 127.0.0.1:47010)")] = None,
) -> None:
    """Send one control message to a running virtual bench (fault injection, status)."""
    from hydraulic_ftc.rig.bench_process import published_address
    from hydraulic_ftc.rig.virtual_bench import control

    try:
        if address is None:
            pub = published_address()
            address = f"{pub[0]}:{pub[1]}" if pub else "127.0.0.1:47010"
        req: dict = {"op": op}
        if set_:
            vals = {}
            for s in set_:
                k, _, v = s.partition("=")
                try:
                    vals[k.strip()] = float(v)
                except ValueError:
                    raise ConfigError(f"--set {s!r}: expected NAME=NUMBER") from None
            req["set"] = vals
        if scenario:
            req["scenario"] = scenario
        rep = control(req, _hostport(address, "address"))
    except HftcError as e:
        fail(str(e))
        return
    print(json.dumps(rep, indent=2))
    if not rep.get("ok"):
        raise typer.Exit(2)


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def register(app: typer.Typer) -> None:
    app.add_typer(rig, name="rig")
