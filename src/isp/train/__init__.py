"""Training and evaluation workflow: trainer, checkpoints, resume, logging, distributed, reports.

Modules, one job each: ``config`` (RunConfig, TrainConfig, ``key=value`` overrides), ``rundir``
(the run directory's layout and start/resume rules), ``run_data`` (a run's datasets and loaders),
``learner`` (policy, EMA, optimiser, schedule), ``trainer`` (the loop), ``periodic_eval`` (what is
measured between epochs), ``action_error`` (open-loop action error), ``checkpoint_dirs`` (checkpoint
directories: atomic writes, top-k, metadata), ``resume`` (``checkpoints/latest`` with everything a
resumed run needs), ``state`` (training state as safetensors + JSON, RNG states),
``checkpoint_eval`` (a checkpoint evaluated in the simulator), ``metrics``, ``console``, ``report``,
``distributed``, ``study`` / ``study_ray`` / ``study_report`` (``isp study``), ``pretrained``, and
``cli_<command>`` for ``isp train``, ``eval``, ``quickstart`` and ``study``.
"""
