"""Reporting: metrics of a run, figures, and the comparison of laws (``veer compare``)."""
