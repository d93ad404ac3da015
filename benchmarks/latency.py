"""Round-trip latency through one real daemon: LOCAL_POSITION_NED out -> setpoint back.

This script plays the vehicle over real loopback UDP: it binds a socket,
sends HEARTBEAT as a PX4 quadrotor already in OFFBOARD and armed (so the
daemon skips straight through prestream, OFFBOARD, arm and climb), answers
every COMMAND_LONG with an ACCEPTED ack, and streams LOCAL_POSITION_NED at
2 m altitude on a circle of radius 2 around the origin.  ``time_boot_ms``
advances 50 ms per message (the daemon's setpoint stream interval), so every
position crosses a stream deadline and every second one also a control
deadline (control.mpc.dt_s = 0.1 s); messages are paced at ``--rate-hz``
wall (default 20/s, i.e. vehicle clock = wall clock).

Measured per sample: ``perf_counter`` just before ``sendto`` of a position
to ``perf_counter`` just after ``recvfrom`` of the daemon's
SET_POSITION_TARGET_LOCAL_NED stamped with that position's time (the
daemon stamps int(t_s * 1000), which is 1 ms low for some stamps: both are
accepted).  Which
samples ran a control step is known exactly from the team bus: the daemon
broadcasts one share per control step, stamped with the same vehicle time,
and this script binds the bus port too (read only between round trips, so
it never wakes up for a share while a setpoint is on its way).

Baseline: a trivial asyncio UDP echo process (same interpreter, same event
loop machinery, no MAVLink) is pinged half-way between positions; its round
trip is what loopback + two Python processes cost, so "added by the daemon"
is the daemon's figure minus the echo's.

    python benchmarks/latency.py [--samples 1000] [--rate-hz 20]

Takes about samples / rate-hz + ~5 s (about 56 s by default).  Last line:
JSON with latency_ms_p50/p99/max, control_tick_latency_ms_p50/p99/max,
stream_only_latency_ms_p50/p99/max, echo_baseline_ms_p50/p99,
added_ms_p50/p99 and control_added_ms_p50/p99 (minus the echo, quantile by
quantile), machine_noisy, late_sends, latency_ms_p99_without_late_sends,
encircle_s, samples, control_samples, no_response, daemon_exit, tick_cpu_us_max.
A setpoint is matched to its position by time stamp, so one that comes back
after the next position was sent still counts (with its long round trip);
``no_response`` counts positions with no setpoint within 1 s.

The machine matters: on 2 shared cores the tails (p99, max) are dominated
by scheduling delay (the bare echo shows it too); the p50 figures and the
differences to the echo are the daemon's own cost.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
from companion.config import companion_yaml  # noqa: E402

from companion.link import codec  # noqa: E402
from companion.link.codec import M, Codec, Command, PositionTarget, TeamShare  # noqa: E402
from companion import processes  # noqa: E402

TARGET_P99_MS = 2.0  # added by the daemon
STREAM_STEP_MS = 50  # = 1 / setpoint_rate_hz (20 Hz)
RADIUS_M, RATE_RAD_S, ALTITUDE_M = 2.0, 0.15, 2.0
OFFBOARD = codec.px4_custom_mode(codec.PX4_MAIN_OFFBOARD)

ECHO_SERVER = r"""
import asyncio, signal
class P(asyncio.DatagramProtocol):
    def connection_made(self, tr): self.tr = tr
    def datagram_received(self, d, a): self.tr.sendto(d, a)
async def main():
    loop = asyncio.get_running_loop()
    tr, _ = await loop.create_datagram_endpoint(P, local_addr=("127.0.0.1", 0))
    print(tr.get_extra_info("sockname")[1], flush=True)
    stop = asyncio.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(s, stop.set)
    await stop.wait()
asyncio.run(main())
"""


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bus_listener() -> socket.socket:
    """Bound like the daemons' team bus (reuse address+port), on a fresh port."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    s.bind(("0.0.0.0", 0))
    s.setblocking(False)
    return s


def pct(a, q) -> float:
    return float(np.percentile(a, q)) if len(a) else float("nan")


def summary(a) -> dict:
    a = np.asarray(a)
    return {"p50": pct(a, 50), "p99": pct(a, 99), "max": float(a.max()) if a.size else float("nan"), "n": int(a.size)}


class FakeVehicle:
    """The PX4 side of the link (already OFFBOARD and armed), driven from main's single loop."""

    def __init__(self, sysid: int, daemon_port: int) -> None:
        self.sysid = sysid
        self.codec = Codec(sysid, codec.MAV_COMP_ID_AUTOPILOT1)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.daemon = ("127.0.0.1", daemon_port)
        self.custom_mode = OFFBOARD
        self.armed = True
        self.tb_ms = 10_000  # vehicle up for 10 s already
        self.commands: dict[int, int] = {}

    def heartbeat(self) -> None:
        base = codec.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (codec.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.sock.sendto(self.codec.heartbeat(M.MAV_TYPE_QUADROTOR, codec.MAV_AUTOPILOT_PX4, base, self.custom_mode, M.MAV_STATE_ACTIVE), self.daemon)

    def position_bytes(self) -> bytes:
        t = self.tb_ms / 1000.0
        a = RATE_RAD_S * t
        v = RADIUS_M * RATE_RAD_S
        return self.codec.local_position(self.tb_ms, RADIUS_M * math.cos(a), RADIUS_M * math.sin(a), -ALTITUDE_M,
                                         -v * math.sin(a), v * math.cos(a), 0.0)

    def on_command(self, cmd: Command) -> None:
        self.commands[cmd.command] = self.commands.get(cmd.command, 0) + 1
        if cmd.command == M.MAV_CMD_DO_SET_MODE:
            main, sub = int(cmd.params[1]), int(cmd.params[2])
            self.custom_mode = codec.px4_custom_mode(main, sub)
        self.sock.sendto(self.codec.command_ack(cmd.command, M.MAV_RESULT_ACCEPTED, cmd.sysid, cmd.compid), self.daemon)
        if cmd.command == M.MAV_CMD_DO_SET_MODE:
            self.heartbeat()  # confirm the mode change at once, as PX4 does on its next heartbeat


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=1000, help="measured round trips (>= 1000 for a meaningful p99)")
    ap.add_argument("--rate-hz", type=float, default=20.0, help="positions per wall second")
    ap.add_argument("--warmup", type=int, default=40, help="round trips discarded after the daemon reaches encircle")
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--encircle-timeout-s", type=float, default=30.0)
    ap.add_argument("--keep-log", action="store_true", help="keep the daemon's config and log (printed path)")
    ap.add_argument("--csv", type=Path, default=None, help="write every sample: time_boot_ms,t_send_s,rtt_ms,control_step")
    args = ap.parse_args()
    t_script = time.monotonic()
    period = 1.0 / args.rate_hz

    work = Path(tempfile.mkdtemp(prefix="bench-latency-"))
    bus = bus_listener()
    bus_port = bus.getsockname()[1]
    daemon_port = free_udp_port()
    veh = FakeVehicle(args.sysid, daemon_port)
    cfg_text = companion_yaml(
        f"udpin:127.0.0.1:{daemon_port}", bus_port, engage="auto", altitude_m=ALTITUDE_M,
        mission={"target": {"north_m": 0.0, "east_m": 0.0}, "radius_m": RADIUS_M, "rate_rad_s": RATE_RAD_S},
        model=str(REPO / "configs" / "qball.yaml"), control=str(REPO / "configs" / "control.yaml"),
    )
    cpath = work / "companion.yaml"
    cpath.write_text(cfg_text)
    log_path = work / "companion.log"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    print(f"python {platform.python_version()}, {os.cpu_count()} cores; daemon link udp 127.0.0.1:{daemon_port}, "
          f"team bus :{bus_port}; {args.samples} samples at {args.rate_hz:g}/s (~{args.samples * period + 5:.0f} s)", flush=True)

    procs: list[subprocess.Popen] = []
    daemon_rc = None
    stats_line = None
    lat, no_resp, echo_rtt, value_changed = [], 0, [], []
    try:
        daemon = processes.spawn([sys.executable, "-m", "companion", "--sysid", str(args.sysid), "--config", str(cpath)],
                                 log_path, env=env, cwd=REPO)
        procs.append(daemon)
        echo = processes.spawn([sys.executable, "-c", ECHO_SERVER], None, env=env, stdout=subprocess.PIPE)
        procs.append(echo)
        echo_addr = ("127.0.0.1", int(echo.stdout.readline()))
        esock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        esock.bind(("127.0.0.1", 0))
        esock.setblocking(False)

        bus_raw: list[bytes] = []
        watched = [veh.sock, esock]  # not the bus: see below
        # Positions awaiting their setpoint, by time_boot_ms: (t_send, phase when sent).  A setpoint
        # that comes back after the next position was sent is still matched to its own position.
        outstanding: dict[int, tuple[float, str]] = {}
        send_late: dict[int, float] = {}
        last_tb, last_t = None, -math.inf
        echo_pending: float | None = None
        last_sp: tuple | None = None
        phase = "engage"  # engage -> warmup -> measure -> stop
        encircle_at = None
        warm = 0
        next_send = time.perf_counter()
        next_hb = next_send
        next_echo = math.inf
        next_logcheck = next_send
        deadline = time.monotonic() + args.encircle_timeout_s
        t_stop = None
        mid = 0.5 * period
        quiet_after = 0.25 * period  # an unanswered position older than this no longer holds back other traffic

        while True:
            now = time.perf_counter()
            idle = last_tb not in outstanding or now - last_t > quiet_after
            # -- the team bus, read only while no round trip is open -----------------
            # The daemon broadcasts its share just before the setpoint of a control step;
            # waking up for it (or decoding it) would delay this script's time stamp of
            # that setpoint (~0.1 ms measured), so the bus socket is not watched: its
            # datagrams queue in the kernel and are drained here, decoded after the run.
            if idle:
                while True:
                    try:
                        bus_raw.append(bus.recv(4096))
                    except BlockingIOError:
                        break
            # -- sending (positions on a fixed wall grid) --------------------------
            if now >= next_send:
                for tb_old in [k for k, (ts, _) in outstanding.items() if now - ts > 1.0]:
                    if outstanding.pop(tb_old)[1] == "measure":
                        no_resp += 1  # no setpoint within 1 s: none is coming
                data = veh.position_bytes()
                last_tb = veh.tb_ms
                t_send = time.perf_counter()
                veh.sock.sendto(data, veh.daemon)
                last_t = t_send
                outstanding[last_tb] = (t_send, phase)
                send_late[last_tb] = t_send - next_send  # > 0: this script itself was not scheduled in time
                veh.tb_ms += STREAM_STEP_MS
                next_send += period
                if next_send < now:  # this process was late: do not burst
                    next_send = now + period
                next_echo = t_send + mid
                idle = False
            if now >= next_hb and idle:
                veh.heartbeat()  # between a position's round trip and the next position
                next_hb += 1.0
            if echo_pending is not None and now - echo_pending > 1.0:
                echo_pending = None  # lost (UDP may drop): ping again next period
            if idle and echo_pending is None and now >= next_echo and phase == "measure":
                echo_pending = time.perf_counter()
                esock.sendto(b"x" * 60, echo_addr)  # ~ a LOCAL_POSITION_NED frame
                next_echo = math.inf

            # -- receiving ---------------------------------------------------------
            wake = min(next_send, next_echo, next_hb if idle else max(next_hb, last_t + quiet_after))
            timeout = max(0.0, wake - time.perf_counter())
            r, _, _ = select.select(watched, [], [], timeout)
            for s in sorted(r, key=lambda s: s is not veh.sock):
                while True:
                    try:
                        data, _ = s.recvfrom(4096)
                    except BlockingIOError:
                        break
                    t_recv = time.perf_counter()
                    if s is esock:
                        if echo_pending is not None:
                            echo_rtt.append(t_recv - echo_pending)
                            echo_pending = None
                        continue
                    for m in veh.codec.decode(data):
                        if isinstance(m, Command) and m.target_system in (0, veh.sysid):
                            veh.on_command(m)
                        elif isinstance(m, PositionTarget):
                            # the daemon stamps int(t_s * 1000): may be 1 ms below the position's stamp
                            tb = m.time_boot_ms if m.time_boot_ms in outstanding else m.time_boot_ms + 1
                            if tb not in outstanding:
                                continue  # e.g. the hold setpoint sent once on shutdown
                            t_sent, sent_phase = outstanding.pop(tb)
                            sp = (m.north_m, m.east_m, m.down_m)
                            if sent_phase == "measure" and phase == "measure":
                                lat.append((tb, t_recv - t_sent, t_sent))
                                value_changed.append(sp != last_sp)
                            elif sent_phase == "warmup":
                                warm += 1
                            last_sp = sp

            # -- progress ------------------------------------------------------------
            now = time.perf_counter()
            if phase in ("engage", "warmup", "measure") and daemon.poll() is not None:
                raise RuntimeError(f"daemon exited early with {daemon.returncode}")
            if phase == "engage" and now >= next_logcheck:
                next_logcheck = now + 0.2
                text = log_path.read_text(errors="replace")
                if "-> encircle" in text:
                    encircle_at = time.monotonic() - t_script
                    print(f"daemon in encircle {encircle_at:.2f} s after start; warming up {args.warmup} round trips", flush=True)
                    phase = "warmup"
                elif time.monotonic() > deadline:
                    raise RuntimeError(f"daemon not in encircle after {args.encircle_timeout_s:g} s")
            elif phase == "warmup" and warm >= args.warmup:
                phase = "measure"
                t_measure = time.monotonic()
            elif phase == "measure" and len(lat) >= args.samples:
                measure_s = time.monotonic() - t_measure
                phase = "stop"
                daemon.send_signal(signal.SIGTERM)  # keep playing the vehicle: it hands over to AUTO.LOITER
                t_stop = time.monotonic()
            elif phase == "stop":
                if daemon.poll() is not None:
                    daemon_rc = daemon.returncode
                    break
                if time.monotonic() - t_stop > 10.0:
                    daemon.kill()
                    daemon.wait()
                    daemon_rc = "killed after 10 s"
                    break
        stop_s = time.monotonic() - t_stop
        no_resp += sum(1 for _, ph in outstanding.values() if ph == "measure")
    except BaseException as exc:
        tail = log_path.read_text(errors="replace").splitlines()[-15:] if log_path.exists() else []
        print(f"latency benchmark failed: {exc!r}\n--- daemon log {log_path} (tail)\n" + "\n".join("    " + s for s in tail), file=sys.stderr)
        args.keep_log = True
        raise
    finally:
        processes.stop(procs, timeout_s=5.0)
        for line in log_path.read_text(errors="replace").splitlines() if log_path.exists() else []:
            if line.startswith("companion stats "):
                stats_line = json.loads(line[len("companion stats "):])
        if not args.keep_log:
            for f in work.iterdir():
                f.unlink()
            work.rmdir()

    bus_codec = Codec(255, 0)
    control_ms = {round(m.time_usec / 1000) for d in bus_raw for m in bus_codec.decode(d) if isinstance(m, TeamShare)}
    tb = np.array([t for t, _, _ in lat])
    ms = np.array([r for _, r, _ in lat]) * 1e3
    changed = np.array(value_changed, dtype=bool)
    is_ctl = np.array([t in control_ms for t in tb], dtype=bool)
    if args.csv:
        t0 = lat[0][2] if lat else 0.0
        args.csv.write_text("time_boot_ms,t_send_s,rtt_ms,control_step\n" + "".join(
            f"{b},{ts - t0:.6f},{r * 1e3:.4f},{int(c)}\n" for (b, r, ts), c in zip(lat, is_ctl)))
        print(f"wrote {args.csv}")
    agree = float(np.mean(is_ctl == changed)) if len(changed) else float("nan")
    all_s, ctl_s, str_s = summary(ms), summary(ms[is_ctl]), summary(ms[~is_ctl])
    late_s = np.array([send_late.get(t, 0.0) for t in tb])
    late = late_s > 1e-3
    clean_s = summary(ms[~late])
    echo_s = summary(np.array(echo_rtt) * 1e3)
    # Added by the daemon, quantile by quantile against the echo process.
    added_p50, added_p99 = all_s["p50"] - echo_s["p50"], all_s["p99"] - echo_s["p99"]
    ctl_added_p50, ctl_added_p99 = ctl_s["p50"] - echo_s["p50"], ctl_s["p99"] - echo_s["p99"]
    noisy = echo_s["p99"] > 1.0  # a bare echo should come back well under 1 ms at p99 on an idle machine

    def row(name, s):
        return f"  {name:<22} n {s['n']:5d}   p50 {s['p50']:6.3f}   p99 {s['p99']:6.3f}   max {s['max']:7.3f} ms"

    print(f"round trip position -> setpoint over loopback UDP ({measure_s:.1f} s of measurement):")
    print(row("overall", all_s))
    print(row("stream only", str_s))
    print(row("with control step", ctl_s))
    print(row("echo baseline", echo_s))
    print(f"  added by the daemon (minus the echo, same quantile): p50 {added_p50:.3f} ms overall, {ctl_added_p50:.3f} ms with control step;"
          f" p99 {added_p99:.3f} ms overall, {ctl_added_p99:.3f} ms with control step")
    print(f"  target: p99 <= {TARGET_P99_MS:g} ms added by the daemon: "
          f"{'met' if max(added_p99, ctl_added_p99) <= TARGET_P99_MS else 'NOT met'}; absolute p99 (no baseline subtracted) "
          f"{max(all_s['p99'], ctl_s['p99']):.3f} ms: {'met' if max(all_s['p99'], ctl_s['p99']) <= TARGET_P99_MS else 'NOT met'}")
    print(f"  this script's own send times: late by p50 {pct(late_s, 50) * 1e3:.3f} ms (wake-up latency), max {late_s.max() * 1e3:.1f} ms; "
          f"{int(late.sum())} positions sent > 1 ms late (the machine stalled); without them p99 {clean_s['p99']:.3f} ms, "
          f"max {clean_s['max']:.3f} ms")
    if noisy:
        print(f"  NOTE: the bare echo's p99 is {echo_s['p99']:.2f} ms: this machine is busy (load average "
              f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores); the tails show scheduling delay, not the daemon's work")
    print(f"  positions without a setpoint back: {no_resp}; control-step share {np.mean(is_ctl):.3f} "
          f"(from team-bus shares; agrees with setpoint changes in {agree:.1%} of samples)")
    if stats_line:
        s = stats_line["stats"]
        print(f"  daemon: exit {daemon_rc}, control ticks {s.get('control_ticks')}, missed deadlines {s.get('missed_deadlines', 0)}, "
              f"setpoints {s.get('setpoints_sent')}, tick_cpu_us_max {stats_line.get('tick_cpu_us_max')}, "
              f"first setpoint {stats_line.get('first_setpoint_s')} s, shut down in {stop_s:.2f} s")
    else:
        print(f"  daemon: exit {daemon_rc}, no stats line")
    print(f"  total {time.monotonic() - t_script:.1f} s wall")
    r3 = lambda x: round(x, 3)  # noqa: E731
    print(json.dumps({
        "latency_ms_p50": r3(all_s["p50"]), "latency_ms_p99": r3(all_s["p99"]), "latency_ms_max": r3(all_s["max"]),
        "control_tick_latency_ms_p50": r3(ctl_s["p50"]), "control_tick_latency_ms_p99": r3(ctl_s["p99"]),
        "control_tick_latency_ms_max": r3(ctl_s["max"]),
        "stream_only_latency_ms_p50": r3(str_s["p50"]), "stream_only_latency_ms_p99": r3(str_s["p99"]),
        "stream_only_latency_ms_max": r3(str_s["max"]),
        "echo_baseline_ms_p50": r3(echo_s["p50"]), "echo_baseline_ms_p99": r3(echo_s["p99"]),
        "added_ms_p50": r3(added_p50), "added_ms_p99": r3(added_p99),
        "control_added_ms_p50": r3(ctl_added_p50), "control_added_ms_p99": r3(ctl_added_p99), "target_added_ms_p99": TARGET_P99_MS,
        "machine_noisy": noisy, "late_sends": int(late.sum()), "latency_ms_p99_without_late_sends": r3(clean_s["p99"]),
        "encircle_s": None if encircle_at is None else round(encircle_at, 2),
        "samples": int(ms.size), "control_samples": ctl_s["n"], "no_response": no_resp,
        "daemon_exit": daemon_rc, "tick_cpu_us_max": stats_line.get("tick_cpu_us_max") if stats_line else None,
    }))
    return 0 if daemon_rc == 0 else 1


def _sigterm(signum, frame):
    raise KeyboardInterrupt


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, _sigterm)  # clean up (finally) on SIGTERM as on Ctrl-C
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        print("interrupted: daemon and echo process stopped", file=sys.stderr)
        sys.exit(130)
