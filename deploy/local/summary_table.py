"""The cells of the load scripts' summary tables (bench.sh, echo-floor.sh, zenoh-patch.sh).

Each script's summary runs with this directory on PYTHONPATH and imports these, so that
a median and a blank cell mean the same in every table.
"""

import statistics


def median(values):
    """The median of the values that are there (None: a run without the figure)."""
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def cell(value, width, digits=0):
    """A right-aligned figure with thousands separators, or '-' for none."""
    return f"{'-':>{width}}" if value is None else f"{value:>{width},.{digits}f}"
