"""slewgear: physics of slewing flexible structures driven through noncircular gears.

Layers (numpy and scipy only; no FMI code here):

* :mod:`slewgear.params` -- parameter dataclasses with units;
* :mod:`slewgear.gears` -- gear-ratio laws, pitch curves, convexity;
* :mod:`slewgear.modes`, :mod:`slewgear.beam`, :mod:`slewgear.articulated` -- structures;
* :mod:`slewgear.drive` -- DC motor + step-down box + noncircular gear;
* :mod:`slewgear.regulator` -- LQR in the seed's sign convention;
* :mod:`slewgear.closed_loop`, :mod:`slewgear.reference` -- the monolithic reference model;
* :mod:`slewgear.paper` -- the numbers printed in the seed paper.
"""

from .articulated import ArticulatedBeams
from .beam import SingleBeam, Structure
from .closed_loop import ClosedLoop, seed_loop
from .drive import DriveOutput, delivered_torque, drive_output
from .gears import (
                    CallableGear,
                    CircularGear,
                    GearLaw,
                    HyperbolicGear,
                    TabulatedGear,
                    convexity,
                    pitch_curves,
)
from .modes import ModalBasis, clamped_free_roots
from .params import BeamParams, MotorParams, ParameterError
from .regulator import LQRResult, design_gain, lqr, regulator_command

__version__ = "0.1.0"

__all__ = [
    "ArticulatedBeams", "BeamParams", "CallableGear", "CircularGear", "ClosedLoop",
    "DriveOutput", "GearLaw",
    "HyperbolicGear", "LQRResult", "ModalBasis", "MotorParams", "ParameterError", "SingleBeam",
    "Structure", "TabulatedGear", "clamped_free_roots", "convexity", "delivered_torque",
    "design_gain", "drive_output", "lqr", "pitch_curves", "regulator_command", "seed_loop",
]
