"""Recorder QoS under CPU load: which subscription history loses fewest states.

The ``plant`` (default panel, 2 kHz state, real time) and the ``recorder`` run as their own
processes beside ``--burners`` CPU burners (``python -c "while True: pass"``, default 2: the
machine's two cores are taken). For each recorder QoS — reliable keep_all, reliable keep_last
depth N — the recorder records for ``--seconds``, is stopped with SIGINT, and the states missing
from its bag are counted exactly from the stamps (the plant publishes one state per 0.5 ms of sim
time and never skips one: a missing stamp is a state lost between the plant and the bag). The
count is taken twice — from the bag's stamps (``state_losses``) and from the recorder's own
``metadata.yaml`` custom_data — and must agree. Configurations are interleaved over ``--rounds``
rounds so a change of background load hits all of them alike.

Run (loopback only, inside a private network namespace):
``unshare -n bash -c 'ip link set lo up && .venv/bin/python bench/recording_qos.py'``
(options: ``--seconds 20 --rounds 2 --depths 10 100 1000 5000 --burners 2``).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # never leave loopback
os.environ.setdefault("ROS_DOMAIN_ID", "49")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from panel_flutter_ros.bag import read_bag  # noqa: E402
from panel_flutter_ros.interfaces.state import stamp_to_ns  # noqa: E402
from panel_flutter_ros.monitoring.offline import state_losses  # noqa: E402

STATE = "/panel/state"


def node(name: str, *ros_args: str, log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "panel_flutter_ros.ros.entry", name, "--ros-args", *ros_args],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=log.open("w"))


def wait_for_line(log: Path, text: str, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while text not in log.read_text(errors="replace"):
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"{log.name}: no {text!r} (rc {proc.poll()}):\n{log.read_text()[-2000:]}")
        time.sleep(0.1)


def stop(proc: subprocess.Popen, timeout: float = 30.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def bag_loss(bag: Path) -> tuple[dict, dict[str, str]]:
    stamps = [stamp_to_ns(m.data.header.stamp) for m in read_bag(bag, topics=[STATE], deserialize=True)]
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return state_losses(np.asarray(stamps, dtype=np.int64)), dict(meta.get("custom_data") or {})


def run_config(label: str, params: list[str], seconds: float, out: Path) -> dict:
    bag_name = label.replace(" ", "_")
    log = out / f"{bag_name}.log"
    rec = node("recorder", "-p", f"output_dir:={out}", "-p", f"bag_name:={bag_name}", *params, log=log)
    wait_for_line(log, "recording ", rec)
    time.sleep(seconds)
    rc = stop(rec)
    bag = out / bag_name
    loss, custom = bag_loss(bag)
    own = custom.get(f"panel_flutter_ros.loss.{STATE}", "")
    own_missing = int(own.split("missing=")[1].split(",")[0]) if "missing=" in own else -1
    return {"label": label, "rc": rc, **loss, "recorder_says_missing": own_missing,
            "dropped_queue_full": int(custom.get("panel_flutter_ros.recorder.dropped_queue_full", "-1"))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--depths", type=int, nargs="+", default=[10, 100, 1000, 5000])
    ap.add_argument("--burners", type=int, default=2)
    args = ap.parse_args()
    configs = [("keep_all", ["-p", "history:=keep_all"])]
    configs += [(f"keep_last {d}", ["-p", "history:=keep_last", "-p", f"queue_depth:={d}"]) for d in args.depths]
    out = Path(tempfile.mkdtemp(prefix="bench_recording_qos_"))
    plant = node("plant", "-p", "real_time_factor:=1.0", log=out / "plant.log")
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.burners)]
    results: dict[str, list[dict]] = {label: [] for label, _ in configs}
    try:
        wait_for_line(out / "plant.log", "piezo_command accepted from", plant)
        time.sleep(2.0)  # publishing
        for r in range(args.rounds):
            for label, params in (configs if r % 2 == 0 else configs[::-1]):
                res = run_config(f"{label} r{r}", params, args.seconds, out)
                results[label].append(res)
                print(f"  round {r}: {label:14s} received {res['received']:6d}  missing {res['missing']:5d} "
                      f"({100 * res['loss_fraction']:.2f} %)  gaps {res['gaps']:3d}  "
                      f"largest {1e3 * res['largest_gap_s']:.1f} ms"
                      f"  [recorder counted {res['recorder_says_missing']}]", flush=True)
    finally:
        for b in burners:
            b.kill()
            b.wait()
        stop(plant)
    print(f"\nrecorder QoS under load ({args.burners} CPU burners on {os.cpu_count()} cores, plant 2 kHz real time, "
          f"{args.rounds} x {args.seconds:g} s each):")
    print(f"{'QoS (reliable)':16s} {'received':>9s} {'missing':>8s} {'loss %':>7s} {'gaps':>5s} {'largest gap':>12s}"
          f" {'agree':>6s}")
    best = None
    for label, rs in results.items():
        rec = sum(r["received"] for r in rs)
        miss = sum(r["missing"] for r in rs)
        frac = miss / (rec + miss) if rec + miss else 0.0
        agree = all(r["recorder_says_missing"] == r["missing"] for r in rs)
        print(f"{label:16s} {rec:9d} {miss:8d} {100 * frac:7.3f} {sum(r['gaps'] for r in rs):5d} "
              f"{1e3 * max(r['largest_gap_s'] for r in rs):10.1f} ms {agree!s:>6s}")
        if best is None or frac < best[1]:
            best = (label, frac)
    print(f"fewest losses: {best[0]}")
    print(f"(bags and logs in {out})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
