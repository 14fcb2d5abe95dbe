"""Resource figures of a run (CPU use of the replay's processes)."""

__all__ = ["cpu_shares"]


def cpu_shares(cpu, wall):
    """Each process's CPU seconds as a share of one core over ``wall``.

    Parameters
    ----------
    cpu : dict of str to float
        CPU seconds per process name.
    wall : float
        The wall time they were spent in, s.

    Returns
    -------
    str
        ``'name 87 %, ...'``, by name.
    """
    return ", ".join(f"{n} {100 * c / wall:.0f} %" for n, c in sorted(cpu.items()))
