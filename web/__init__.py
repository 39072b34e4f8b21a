"""The web UI of veer: a viser app that is one more Zenoh client of the controller.

Only :mod:`transport` and :mod:`robots` are imported from here; nothing imports ``web``
(docs/architecture.md). The app runs in its own process (``veer web``, see :mod:`web.node`).
"""
