"""The checks behind ``make reliability`` (``experiments/reliability.py``, issue 12).

``runs`` (a tiny training run; damaged checkpoints, a full disk, non-finite values),
``kills`` (the SIGKILL soak; also the worker it starts), ``fuzz`` (hypothesis over every parser
of user files; hypothesis is a dev dependency, imported only here), ``inputs`` (bad export and
inference inputs). Each check returns ``{"tried": n, "passed": m, "cases": [...]}``.
"""
