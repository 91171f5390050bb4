"""arfm.eval: evaluation on the embedded Meta-World benchmark (docs/benchmark.md).

- :mod:`arfm.eval.protocol`  the policy interface the runner drives
- :mod:`arfm.eval.runner`    ``Runner(RunnerConfig(...)).run(policy) -> dict``
- :mod:`arfm.eval.config`    ``RunnerConfig``
- :mod:`arfm.eval.metrics`   success rate, 95% Wilson interval, negative backward transfer
- :mod:`arfm.eval.policies`  the scripted-expert and random reference policies
- :mod:`arfm.eval.learned`   a trained flow policy (pi0_mini, reinbot) behind the protocol
- :mod:`arfm.eval.loaders`   checkpoint loaders: a learned policy for ``arfm eval --checkpoint``
- :mod:`arfm.eval.pool`      environment slots stepped in this process or in worker processes
"""
