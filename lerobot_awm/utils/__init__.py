"""Infrastructure shared by the policy, the suites and the runner: the in-memory frame cache, atomic files,
distributed reductions, config error logging."""
