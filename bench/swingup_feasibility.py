"""Is a board feasible? Classical controllers swing up and hold each real-style board, or fail to.

    python bench/swingup_feasibility.py [--devices YAML ...] [--starts 5] [--search 0] [--json PATH]

A sim-to-real claim is measured on boards on which a swing-up exists (issue 21): a board that no
controller can swing up within the arm's travel measures nothing a learner could recover. This
bench shows, per board (default: every ``config/devices/virtual_qube*.yaml`` with ``real_style``
enabled), whether one of these swings it up and holds it:

- the energy swing-up with LQR catch (:class:`rl_hil.control.qube_baselines.EnergySwingUp`) on
  the board's own parameter set, in the tutorial's and the courseware's tuning;
- the same controllers **compensated** with the board's exact effects: the state predicted through
  the transport delay with the commands in flight, the dead zone inverted, the friction fed forward
  (what knowing the rig buys). The oracle reads the board's config; a learner never does.

Per start: 20 s from hanging (±0.3 rad and rad/s, validation's spread), through the HAL's sim device
(HAL velocity estimates, encoder quantization and noise, the board's own timing). A start succeeds
as a validation run does (:func:`rl_hil.evaluation.compare.is_success`): upright (|wrap α| < 10°)
from some time ≤ 5 s to the end, |θ| < 150° throughout. A board is **feasible** when a swing-up
exists from every start: some controller succeeds from it (these controllers guard the arm's travel
crudely, so one tuning may overrun ±150° from a start where the other does not; what is asked is
whether a swing-up exists, not whether one classical law finds it every time). A file named ``*infeasible_example*`` is expected to be
rejected; the bench exits 1 if any other board is infeasible or that one is not.

``--search N`` also tries N random gain sets of the compensated controller on each rejected board,
with the largest swing (degrees from hanging) each reached: what "stops short of upright" means.
Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

from bench._harness import REPO, machine_info, machine_line, write_json
from rl_hil.board.virtual_qube import VirtualQube, VirtualQubeConfig
from rl_hil.config.checks import from_mapping
from rl_hil.control.qube_baselines import COURSEWARE_SWINGUP, TUTORIAL_SWINGUP, EnergySwingUp
from rl_hil.hal.device import DeviceConfig, create_device
from rl_hil.plants.actuator import coulomb_friction_volts, dead_zone
from rl_hil.plants.qube import ARM_TRAVEL_DEG, rk4_step, wrap_angle
from rl_hil.wire.protocol import VOLTAGE_LIMIT_V

RATE_HZ = 100.0
EPISODE_S = 20.0
START_SPREAD = 0.05
"""Half-width of the uniform offsets of the hanging start [rad, rad/s]: near rest, as the loop's starts."""
HOLD_S = 1.0
UPRIGHT_RAD = math.radians(10.0)
SUCCESS_WITHIN_S = 5.0
"""Upright by this time [s]: the real-style boards' target (the courseware plant needs about 2.5 s)."""
DEVICES = REPO / "config" / "devices"
TUNINGS = {"tutorial tuning": TUTORIAL_SWINGUP, "courseware tuning": COURSEWARE_SWINGUP}


class Compensated:
    """An inner state-feedback controller given the board's exact effects: it sees the state
    predicted ``delay`` ahead with the commands in flight (courseware model, 1 ms RK4), and its
    voltage gets the friction fed forward and the dead zone inverted."""

    def __init__(self, inner, params, effects: dict, voltage_limit_v: float = VOLTAGE_LIMIT_V) -> None:
        self.inner, self.k = inner, params.constants()
        self.dead_zone_v, self.friction_nm = effects["dead_zone_v"], effects["coulomb_friction_nm"]
        self.delay_periods = round(effects["transport_delay_s"] * RATE_HZ)
        self.limit = voltage_limit_v
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        self.in_flight = [0.0] * self.delay_periods

    def voltage(self, state: np.ndarray) -> float:
        x = tuple(float(s) for s in state)
        for command in self.in_flight:
            for _ in range(10):
                volts = dead_zone(command, self.dead_zone_v)
                volts -= coulomb_friction_volts(x[2], self.friction_nm, self.k.torque_per_volt)
                x = rk4_step(*x, volts, 1e-3, self.k)
        volts = self.inner.voltage(np.array(x))
        volts += coulomb_friction_volts(x[2], self.friction_nm, self.k.torque_per_volt)
        if abs(volts) > 1e-9:
            volts += math.copysign(self.dead_zone_v, volts)
        volts = float(np.clip(volts, -self.limit, self.limit))
        if self.delay_periods:
            self.in_flight = self.in_flight[1:] + [volts]
        return volts


def load_board(path: Path) -> VirtualQubeConfig:
    return from_mapping(VirtualQubeConfig, yaml.safe_load(Path(path).read_text()) or {})


def real_style_boards() -> list[Path]:
    """Every board file under config/devices/ with real_style enabled."""
    return [path for path in sorted(DEVICES.glob("virtual_qube*.yaml")) if load_board(path).real_style.enabled]


def effects_of(config: VirtualQubeConfig) -> dict:
    rs = config.real_style
    return {
        "coulomb_friction_nm": rs.coulomb_friction_nm,
        "dead_zone_v": rs.dead_zone_v,
        "transport_delay_s": rs.transport_delay_s,
    }


def run(config: VirtualQubeConfig, controller, seed: int) -> dict:
    """One 20 s episode from hanging: success, upright fraction, first upright time [s], largest swing [deg]."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.0, 1.0, 4) * START_SPREAD
    start = (float(u[0]), math.pi + float(u[1]), float(u[2]), float(u[3]))
    episode = dataclasses.replace(config, state_rate_hz=RATE_HZ, initial_state=start, seed=seed)
    device = create_device(
        DeviceConfig(
            backend="sim", voltage_limit_v=episode.voltage_limit_v, sim={**dataclasses.asdict(episode), "step_s": 0.01}
        )
    )
    controller.reset()
    steps = round(EPISODE_S * RATE_HZ)
    upright = np.zeros(steps, dtype=bool)
    swing = max_theta = 0.0
    device.open()
    try:
        device.enable()
        for k in range(steps):
            sample = device.read()
            state = np.array(
                [
                    sample.arm_angle_rad,
                    sample.pendulum_angle_rad,
                    sample.arm_velocity_rad_s,
                    sample.pendulum_velocity_rad_s,
                ]
            )
            from_upright = abs(float(wrap_angle(state[1])))
            swing = max(swing, math.pi - from_upright)
            max_theta = max(max_theta, abs(float(state[0])))
            upright[k] = from_upright < UPRIGHT_RAD
            device.write_voltage(float(np.clip(controller.voltage(state), -VOLTAGE_LIMIT_V, VOLTAGE_LIMIT_V)))
    finally:
        device.close()
    final = len(upright) - int(np.argmin(upright[::-1])) if not upright.all() else 0
    upright_from_s = final / RATE_HZ if upright[-1] else math.inf
    held = bool(upright[-1]) and (steps - final) >= round(HOLD_S * RATE_HZ)
    first = int(np.argmax(upright)) / RATE_HZ if upright.any() else None
    success = held and upright_from_s <= SUCCESS_WITHIN_S and math.degrees(max_theta) < ARM_TRAVEL_DEG
    return {
        "success": success,
        "upright_fraction": float(upright.mean()),
        "first_upright_s": first,
        "max_swing_deg": math.degrees(swing),
        "max_abs_theta_deg": math.degrees(max_theta),
    }


def controllers(config: VirtualQubeConfig) -> dict:
    """Name -> factory of the classical controllers tried on a board (its own parameters)."""
    params = VirtualQube(config).params
    effects = effects_of(config)
    made = {}
    for tuning, gains in TUNINGS.items():
        made[f"energy swing-up, {tuning}"] = lambda gains=gains: EnergySwingUp(params, gains)
        made[f"compensated, {tuning}"] = lambda gains=gains: Compensated(EnergySwingUp(params, gains), params, effects)
    return made


def board_rows(path: Path, starts: int) -> tuple[list[dict], int]:
    """(a row per controller, the starts some controller succeeded from)."""
    config = load_board(path)
    rows, swung_up = [], np.zeros(starts, dtype=bool)
    for name, make in controllers(config).items():
        runs = [run(config, make(), seed) for seed in range(starts)]
        swung_up |= np.array([r["success"] for r in runs])
        firsts = [r["first_upright_s"] for r in runs if r["first_upright_s"] is not None]
        rows.append(
            {
                "board": path.stem,
                "controller": name,
                "successes": sum(r["success"] for r in runs),
                "starts": starts,
                "upright_fraction": float(np.mean([r["upright_fraction"] for r in runs])),
                "first_upright_s": float(np.median(firsts)) if firsts else None,
                "max_swing_deg": float(max(r["max_swing_deg"] for r in runs)),
                "max_abs_theta_deg": float(max(r["max_abs_theta_deg"] for r in runs)),
            }
        )
    return rows, int(swung_up.sum())


def random_gains(rng: np.random.Generator):
    return dataclasses.replace(
        COURSEWARE_SWINGUP,
        energy_gain=float(10 ** rng.uniform(3.5, 5.5)),
        acceleration_limit_rad_s2=float(10 ** rng.uniform(2.0, 3.5)),
        energy_target_fraction=float(rng.uniform(0.0, 3.0)),
        arm_kp=float(rng.uniform(0.0, 40.0)),
        arm_kd=float(rng.uniform(0.0, 4.0)),
        arm_guard_rad=math.radians(float(rng.uniform(90.0, 148.0))),
        arm_braking_rad_s2=float(rng.uniform(30.0, 200.0)),
    )


def search(path: Path, count: int) -> dict:
    """``count`` random gain sets of the compensated controller on one start of a board."""
    config = load_board(path)
    params, effects = VirtualQube(config).params, effects_of(config)
    rng = np.random.default_rng(0)
    runs = [
        run(config, Compensated(EnergySwingUp(params, random_gains(rng)), params, effects), 0) for _ in range(count)
    ]
    return {
        "board": path.stem,
        "gain_sets": count,
        "successes": sum(r["success"] for r in runs),
        "reached_upright": sum(r["first_upright_s"] is not None for r in runs),
        "largest_swing_deg": max(r["max_swing_deg"] for r in runs),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--devices", type=Path, nargs="+", help="board YAMLs (default: every real-style board)")
    parser.add_argument("--starts", type=int, default=5, help="starts from hanging per controller and board")
    parser.add_argument("--search", type=int, default=0, help="random gain sets tried on each rejected board")
    parser.add_argument("--json", type=Path, default=REPO / "out" / "bench_swingup_feasibility.json")
    args = parser.parse_args(argv)
    if args.starts < 1 or args.search < 0:
        parser.error("--starts must be >= 1 and --search >= 0")
    info = machine_info(numpy=np.__version__)
    print(machine_line("swingup_feasibility", info))
    started = time.perf_counter()
    rows, verdicts, searches = [], {}, []
    for path in args.devices or real_style_boards():
        board, swung_up = board_rows(path, args.starts)
        rows += board
        expected = "infeasible_example" not in path.stem
        verdicts[path.stem] = {
            "feasible": swung_up == args.starts,
            "starts_swung_up": swung_up,
            "expected_feasible": expected,
        }
        if not verdicts[path.stem]["feasible"] and args.search:
            searches.append(search(path, args.search))
    wall = time.perf_counter() - started

    print(
        f"| board | controller | successes of {args.starts} | upright fraction | first upright [s] | largest swing [deg] | max abs theta [deg] |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        first = "never" if r["first_upright_s"] is None else f"{r['first_upright_s']:.2f}"
        print(
            f"| {r['board']} | {r['controller']} | {r['successes']}/{r['starts']} | {r['upright_fraction']:.2f} | {first} "
            f"| {r['max_swing_deg']:.0f} | {r['max_abs_theta_deg']:.0f} |"
        )
    for s in searches:
        print(
            f"search on {s['board']}: {s['gain_sets']} random gain sets of the compensated swing-up, {s['successes']} "
            f"succeeded, {s['reached_upright']} reached upright; largest swing {s['largest_swing_deg']:.0f} deg from hanging"
        )
    wrong = [name for name, v in verdicts.items() if v["feasible"] != v["expected_feasible"]]
    for name, v in verdicts.items():
        print(
            f"{name}: {'feasible' if v['feasible'] else 'INFEASIBLE'} (swung up and held from {v['starts_swung_up']} of "
            f"{args.starts} starts by some controller){'' if name not in wrong else '  NOT AS EXPECTED'}"
        )
    print(f"wall time {wall:.0f} s")
    write_json(
        args.json,
        {
            "machine": info,
            "rows": rows,
            "verdicts": verdicts,
            "search": searches,
            "wall_s": wall,
            "starts": args.starts,
        },
    )
    return 1 if wrong else 0


if __name__ == "__main__":
    sys.exit(main())
