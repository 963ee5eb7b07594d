"""The front ends: thin layers over :class:`sync_env.core.SyncCore`, siblings of one another.

- :mod:`~sync_env.fronts.parallel_env`: the PettingZoo ParallelEnv (B = 1).
- :mod:`~sync_env.fronts.vector_env`: every array batched over B envs, autoreset.
- :mod:`~sync_env.fronts.single_agent`: one learned follower as a Gymnasium env.
- :mod:`~sync_env.fronts.sb3_vec_env`: the SB3 VecEnv adapter (needs stable-baselines3).
- :mod:`~sync_env.fronts.spaces`: the observation, action and state boxes they share.
"""
