# The recipes' default multirun launcher (`-m`): local parallel processes with joblib
# (hydra-joblib-launcher, in the `sweeps` extra). One job per core by default; each job uses
# `threads` torch threads (default 1), so n_jobs x threads should not exceed the cores.
# Named by its class rather than by the plugin's `joblib` config so that single runs work
# without the plugin installed.
_target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
n_jobs: -1        # -1: all cores; e.g. hydra.launcher.n_jobs=4
prefer: processes
verbose: 0
