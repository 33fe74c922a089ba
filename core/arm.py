"""The arm's fixed numbers that several layers share (one definition each)."""

from __future__ import annotations

DT = 0.004  # s: the xArm controller's command cycle (250 Hz); every setpoint stream is on this clock
# rad, J1..J6: where every plan starts unless the request gives "start": the arm folded beside the
# armrest, clear of the user and the chair (checked collision-free in every shipped scene by the tests).
HOME = (0.0, -0.5, -1.0, 0.0, 1.5, 0.0)
