"""The reference study's drive, for every test that simulates it (``tests/conftest.py``'s fixtures too).

One definition: the literal ``SquareWave(2.0, freq, 0.163)`` was written out
in twenty places.
"""

import bayespend as bp

#: The reference study's square drive: q = 2 N m on joint 1, initial phase 0.163 rad.
REFERENCE_Q = 2.0
REFERENCE_PHASE = 0.163


def reference_drive(freq):
    """The reference study's square drive at ``freq`` (Hz)."""
    return bp.SquareWave(REFERENCE_Q, freq, REFERENCE_PHASE)
