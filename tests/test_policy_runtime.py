"""rl_hil.runtime.policy_runtime: the shipped swing-up actor gives the env's voltages, and a file that does
not fit the loop (rate, layout, env, corruption) is refused with a message saying why."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rl_hil.agents.export import load_policy
from rl_hil.config.checks import ConfigError
from rl_hil.envs.qube import QubeSwingUpEnv
from rl_hil.runtime.policy_runtime import PolicyRuntime, resolve_function

REPO = Path(__file__).resolve().parents[1]
QUBE_POLICY = REPO / "models" / "ddpg_qube" / "policy.npz"
MOTOR_POLICY = REPO / "models" / "ddpg_motor" / "policy.npz"


def rewrite_header(tmp_path: Path, change) -> Path:
    """A copy of the shipped QUBE policy with its JSON header edited by ``change(header)``."""
    with np.load(QUBE_POLICY, allow_pickle=False) as npz:
        arrays = {name: npz[name] for name in npz.files}
    header = json.loads(str(arrays["header"][()]))
    change(header)
    arrays["header"] = np.array(json.dumps(header))
    out = tmp_path / "edited.npz"
    with open(out, "wb") as handle:
        np.savez(handle, **arrays)
    return out


def test_runtime_voltages_equal_the_env_rollout():
    runtime = PolicyRuntime.load(QUBE_POLICY, control_rate_hz=100.0)
    policy = load_policy(QUBE_POLICY)
    env = QubeSwingUpEnv(policy.metadata["env_config_resolved"])
    obs, info = env.reset(seed=3)
    voltages = []
    for _ in range(300):
        theta, alpha, theta_dot, alpha_dot = env.state
        raw, requested = runtime.act(theta, alpha, theta_dot, alpha_dot)
        np.testing.assert_array_equal(runtime.observation(theta, alpha, theta_dot, alpha_dot), obs)
        action = policy(obs)
        assert raw == float(action[0])
        obs, _, _, _, info = env.step(action)
        assert runtime.env_voltage(requested) == info["voltage_v"]  # bit for bit
        assert requested == info["voltage_v"]  # |a| ≤ 1 for a tanh actor: no saturation involved
        voltages.append(requested)
    # The rollout is a real swing-up, not a constant: both signs, near the limit.
    assert max(voltages) > 6.0 and min(voltages) < -6.0


def test_runtime_metadata_and_no_torch():
    runtime = PolicyRuntime.load(QUBE_POLICY, control_rate_hz=100, joint_names=["arm", "pendulum"])
    assert runtime.env_id == "rl_hil/QubeSwingUp-v0"
    assert runtime.voltage_limit_v == 12.0
    assert runtime.arm_limit_rad == pytest.approx(math.radians(150.0))
    assert runtime.joint_names == ("arm", "pendulum")
    assert "100 Hz" in runtime.describe()
    code = (
        "import sys\nfrom rl_hil.runtime.policy_runtime import PolicyRuntime\n"
        f"r = PolicyRuntime.load({str(QUBE_POLICY)!r}, control_rate_hz=100)\nr.act(0.0, 3.0, 0.0, 0.0)\n"
        "sys.exit('torch' in sys.modules)\n"
    )
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO, timeout=120).returncode == 0


def test_runtime_act_refuses_non_finite_state():
    runtime = PolicyRuntime.load(QUBE_POLICY, control_rate_hz=100)
    with pytest.raises(ValueError, match="non-finite"):
        runtime.act(math.nan, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("rate", [500.0, 1000.0, 99.0, 100.001])
def test_wrong_rate_is_refused(rate):
    with pytest.raises(ValueError, match=r"sample time 0\.01 s does not match control_rate_hz"):
        PolicyRuntime.load(QUBE_POLICY, control_rate_hz=rate)


def test_rate_within_tolerance_passes():
    PolicyRuntime.load(QUBE_POLICY, control_rate_hz=100.0 * (1 + 1e-8))


@pytest.mark.parametrize("rate", [0, -100.0, math.nan, math.inf, "100", True])
def test_bad_rate_value_is_a_config_error(rate):
    with pytest.raises(ConfigError, match="control_rate_hz"):
        PolicyRuntime.load(QUBE_POLICY, control_rate_hz=rate)


def test_sample_time_from_the_file_decides_the_rate(tmp_path):
    def to_1khz(header):
        header["sample_time_s"] = header["env_config_resolved"]["sample_time_s"] = 0.001

    path = rewrite_header(tmp_path, to_1khz)
    assert PolicyRuntime.load(path, control_rate_hz=1000).sample_time_s == 0.001
    with pytest.raises(ValueError, match="trained at 1000 Hz"):
        PolicyRuntime.load(path, control_rate_hz=100)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda h: h.update(observation_names=list(reversed(h["observation_names"]))), "observation layout"),
        (lambda h: h.update(observation_function="os:system"), "outside rl_hil"),
        (lambda h: h.update(observation_function="rl_hil.envs.qube:no_such"), "has no function"),
        (lambda h: h.update(observation_function="rl_hil.envs.motor:tracking_observation"), "observation_function"),
        (lambda h: h.update(observation_function="rl_hil.envs.qube.qube_observation"), "module:function"),
        (lambda h: h.pop("observation_function"), "no observation_function"),
        (lambda h: h.pop("env_config_resolved"), "no env_config_resolved"),
        (lambda h: h["env_config_resolved"]["observation"].update(theta_dot_max_rad_s=-1.0), "theta_dot_max_rad_s"),
        (lambda h: h["env_config_resolved"].update(sample_time_s=0.002), "env_config_resolved.sample_time_s"),
        (lambda h: h.update(action_low=[-2.0]), "action bounds"),
        (lambda h: h.update(env_id="rl_hil/Unknown-v0"), "drives only"),
    ],
)
def test_files_that_do_not_fit_are_refused(tmp_path, change, message):
    path = rewrite_header(tmp_path, change)
    with pytest.raises(ValueError, match=message):
        PolicyRuntime.load(path, control_rate_hz=100)


def test_motor_policy_is_refused_with_the_reason():
    with pytest.raises(ValueError, match="DC-motor envs need a speed reference"):
        PolicyRuntime.load(MOTOR_POLICY, control_rate_hz=100)


def test_observation_scales_come_from_the_file(tmp_path):
    path = rewrite_header(tmp_path, lambda h: h["env_config_resolved"]["observation"].update(theta_dot_max_rad_s=10.0))
    runtime = PolicyRuntime.load(path, control_rate_hz=100)
    assert runtime.observation(0.0, 0.0, 5.0, 0.0)[4] == np.float32(0.5)


@pytest.mark.parametrize("names", [["arm"], ["a", "a"], ["a", ""], ["a", "b", "c"]])
def test_bad_joint_names(names):
    with pytest.raises(ConfigError, match="joint_names"):
        PolicyRuntime.load(QUBE_POLICY, control_rate_hz=100, joint_names=names)


def test_missing_truncated_and_foreign_files(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        PolicyRuntime.load(tmp_path / "nope.npz", control_rate_hz=100)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(QUBE_POLICY.read_bytes()[:5000])
    with pytest.raises(ValueError, match="not a valid rl_hil policy file"):
        PolicyRuntime.load(truncated, control_rate_hz=100)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"\x00" * 100)
    with pytest.raises(ValueError, match="not a valid rl_hil policy file"):
        PolicyRuntime.load(garbage, control_rate_hz=100)
    folder = tmp_path / "folder.npz"
    folder.mkdir()
    with pytest.raises(ValueError, match="not a file"):
        PolicyRuntime.load(folder, control_rate_hz=100)
    copy = tmp_path / "copy.npz"
    shutil.copy(QUBE_POLICY, copy)
    copy.chmod(0)
    if not copy.is_file() or _readable(copy):
        return  # running as root: permissions do not bite
    with pytest.raises(ValueError, match="cannot be read"):
        PolicyRuntime.load(copy, control_rate_hz=100)


def _readable(path: Path) -> bool:
    try:
        path.read_bytes()
        return True
    except PermissionError:
        return False


def test_resolve_function_only_inside_rl_hil():
    from rl_hil.envs.qube import qube_observation

    assert resolve_function("rl_hil.envs.qube:qube_observation") is qube_observation
    with pytest.raises(ValueError, match="outside rl_hil"):
        resolve_function("rl_hil_evil.mod:f")
    with pytest.raises(ValueError, match="cannot import"):
        resolve_function("rl_hil.no_such_module:f")
