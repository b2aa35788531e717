"""Action decoders: normalized action chunks -> joint trajectories, with analytic pull-backs.

Joint decoders live in :mod:`nudge.decoders.joint`, end-effector decoders (IK) in
:mod:`nudge.decoders.eef`; all share :class:`nudge.decoders.base.ActionDecoder`.
"""

from nudge.decoders.base import ActionDecoder, Decoder, revcumsum
from nudge.decoders.eef import EEFDelta, EEFPose
from nudge.decoders.joint import JointDelta, JointPose
from nudge.decoders.normalize import MODES, Normalizer

__all__ = ["Decoder", "ActionDecoder", "JointPose", "JointDelta", "EEFPose", "EEFDelta", "Normalizer", "MODES",
           "revcumsum"]
