"""Schedulers: the one ask/tell :mod:`~.base` with the plans of :mod:`~.paper` and :mod:`~.repeatability` (public API: :mod:`tensegrity_qd.core`)."""
