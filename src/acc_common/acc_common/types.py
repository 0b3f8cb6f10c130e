"""Type names the cores share (no ROS import).

The laws take one vehicle's numbers or a batch's arrays through the same code, so their
arguments and results are ``Real``: a float, or a numpy array of any shape.
"""

from __future__ import annotations

from typing import Any

#: A number for one vehicle, an array for a batch (the cores broadcast).  numpy's stubs cannot
#: say "a float or an array that broadcasts like one" (``float | ndarray`` makes every array
#: method an error on the float), so to the type checker it is Any; the name documents it.
Real = Any
