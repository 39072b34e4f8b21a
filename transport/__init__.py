"""Networked I/O of veer over Zenoh: key expressions, JSON messages, sessions and channels.

Only this package imports ``zenoh``. :mod:`transport.keys`, :mod:`transport.messages` and
:mod:`transport.errors` do not, so they can be used (and tested) without a network.
"""
