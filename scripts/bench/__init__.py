"""The benchmark's parts, a module per measured thing (``scripts/benchmark.py``).

``measuring`` (the clock, repeats, printing and the ``Run``), ``peers``
(MPE2, VMAS), then one module per section: ``single`` (``FormationEnv``
against MPE2), ``batched`` (``BatchedFormationEnv`` against VMAS),
``follower_vector`` (the Gymnasium face), ``render`` (``rgb_array``
frames/s), ``rhlf`` (RH-LF actions/s),
``ppo`` (the env's share of PPO training), ``memory``, ``soak``; and
``targets``, the table the run is judged by.
"""

import os

# numpy, the kernels and torch on one thread, set before any of them loads.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
