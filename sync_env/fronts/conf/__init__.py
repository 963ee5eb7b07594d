"""BenchMARL's task configs for sync-env, as BenchMARL keeps its own: ``task/sync_env/<task>.yaml``.

``SyncEnvTask.RL.get_from_yaml()`` reads them from here; BenchMARL's Hydra entry point
finds them with ``hydra.searchpath=[pkg://sync_env.fronts.conf]`` (see
:mod:`sync_env.fronts.benchmarl_task`).
"""
