defaults:
  - sync_env_paper_config
  - _self_

# a sync_env preset (sync_env.PRESETS); the task's scenario
preset: paper
# any Scenario field, e.g. {torque_limit: 30.0, horizon: 5.0}
overrides: {}
# "float32" or "float64": MAPPO's critic needs the state in the observations' dtype
obs_dtype: float32
