"""Development tooling (not needed to drive a robot): the benchmark, the results page and
the doc generators."""
