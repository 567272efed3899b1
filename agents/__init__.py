"""Controllers, evaluation, the PPO trainer and the ``jamgym`` command line."""
