"""The sampler's progress bar: the ESS reached against the target, or steps against the cap.

Its own module because what the user sees of a run (tqdm on stderr, shown
only when asked) is apart from how the run is made and when it stops.
"""

from __future__ import annotations

__all__ = ["ProgressBar"]


class ProgressBar:
    """tqdm on stderr: the ESS reached against the target, or steps against the cap.

    Parameters
    ----------
    enabled : bool
        False: every method does nothing (tqdm is not imported).
    target_ess : float or None
        Show the ESS against it; None: show steps against ``to_run``.
    to_run : int
        Steps this run is to make at most.
    start_iteration : int
        Steps stored before this run (a resume).
    """

    def __init__(self, enabled, target_ess, to_run, start_iteration):
        self._bar = None
        self._by_ess = target_ess is not None
        if not enabled:
            return
        from tqdm.auto import tqdm

        if self._by_ess:
            self._bar = tqdm(total=int(target_ess), desc="ESS", unit="", dynamic_ncols=True,
                             bar_format="{desc} {n:.0f}/{total} |{bar}| {elapsed}<{remaining}, {postfix}")
        else:
            self._bar = tqdm(total=int(to_run), desc="steps", dynamic_ncols=True)
        self._steps = start_iteration

    def step(self):
        """One more step finished."""
        if self._bar is None:
            return
        self._steps += 1
        if self._by_ess:
            self._bar.set_postfix_str(f"step {self._steps}", refresh=False)
        else:
            self._bar.update(1)

    def ess(self, value):
        """The ESS reached (an estimate or ArviZ's), shown against the target."""
        if self._bar is not None and self._by_ess:
            self._bar.n = min(float(value), self._bar.total)
            self._bar.refresh()

    def close(self):
        """Close the bar (a no-op when it is not shown)."""
        if self._bar is not None:
            self._bar.close()
