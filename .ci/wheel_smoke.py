"""Run by .ci/wheel_check.sh inside a fresh venv holding only the installed wheel.

Arguments: the checkout's root and the wheel file. Checks that the wheel holds every shipped
preset, policy and weight file of the checkout, that the package imports from the venv (not the
checkout), and that both envs run one step of a planner (``smppi``; ``smppi_mu`` on the kart, which
plans through the shipped friction-aware weights) and of SAC, each built by ``make_agent`` on the
env ``agent_env_kwargs`` names.
"""

import importlib.metadata
import sys
import zipfile
from pathlib import Path

root, wheel = Path(sys.argv[1]).resolve(), Path(sys.argv[2])

names = set(zipfile.ZipFile(wheel).namelist())
expected = [
    f"smppi_gym/preset_files/{kind}/{p.name}"
    for kind in ("agents", "envs")
    for p in sorted((root / kind).glob("*.toml"))
]
expected += [
    f"smppi_gym/{d}/{p.name}"
    for d in ("policies", "models/weights")
    for p in sorted((root / "smppi_gym" / d).iterdir())
    if p.suffix in (".pt", ".json")
]
missing = [n for n in expected if n not in names]
assert not missing, f"the wheel lacks {missing}"
print(f"wheel holds all {len(expected)} presets, policies and weight files")

import gymnasium as gym  # noqa: E402

import smppi_gym  # noqa: E402
from smppi_gym.agents import agent_env_kwargs, make_agent  # noqa: E402

package = Path(smppi_gym.__file__).resolve()
assert root not in package.parents, f"smppi_gym imported from the checkout: {package}"
assert Path.cwd().resolve() not in package.parents
assert smppi_gym.__version__ == importlib.metadata.version("smppi-gym")
print(f"smppi_gym {smppi_gym.__version__} from {package.parent}")

for env_id, presets in (
    ("smppi_gym/PendulumSwingUp-v0", ("smppi", "sac")),
    ("smppi_gym/KartTrack-v0", ("smppi_mu", "sac")),
):
    for preset in presets:
        kwargs = agent_env_kwargs(env_id, preset)
        env = gym.make(env_id, **kwargs)
        agent = make_agent(env_id, preset, env_kwargs=kwargs)
        obs, info = env.reset(seed=0)
        agent.reset(seed=0)
        action = agent.act(obs, info)
        assert env.action_space.contains(action.astype(env.action_space.dtype)), action
        obs, reward, *_ = env.step(action)
        assert obs.shape == env.observation_space.shape
        print(f"{env_id} {preset} {kwargs}: action {action}, reward {float(reward):.3f}")
        env.close()
