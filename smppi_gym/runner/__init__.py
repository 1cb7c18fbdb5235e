"""The episode runner, split by job: :mod:`~smppi_gym.runner.specs` (what to run),
:mod:`~smppi_gym.runner.episodes` (run one, its typed record, its file),
:mod:`~smppi_gym.runner.backends` (serial, local processes, Ray; resume),
:mod:`~smppi_gym.runner.report` (CSV, summary, table) and :mod:`~smppi_gym.runner.figures`.
Env specifics come from the env's suite (:mod:`smppi_gym.suites`); nothing here names an env."""
