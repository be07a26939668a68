"""clgo-env: closed-loop lane keeping with monocular 3D lane perception under dynamic camera pitch."""
from gymnasium.envs.registration import register, registry

ENV_ID = "clgo_env/LaneKeeping-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="clgo_env.env:LaneKeepingEnv")
