"""Scene description (stage 1): bodies, joints, cuts and gravity as plain Python data, their
validation (every error names its body, joint or field), and the discretisation of flexible
bodies by assumed modes (:class:`Beam`, :class:`Tether`, :class:`Plate`, :class:`ModalBody`)."""

from ._errors import AccuracyWarning, FlexmbWarning, PhysicsWarning, SceneError
from ._flexible import Beam, FlexData, ModalBody, Plate, Tether
from ._joints import Cut, Fixed, Free, General, Joint, Prismatic, Revolute, Spherical, Universal
from ._scene import Body, CentralGravity, NoGravity, Scene, UniformGravity

__all__ = [
    "Body", "Joint", "Fixed", "Revolute", "Prismatic", "Universal", "Spherical", "Free", "General",
    "Cut", "NoGravity", "UniformGravity", "CentralGravity", "Scene", "SceneError",
    "FlexmbWarning", "PhysicsWarning", "AccuracyWarning",
    "Beam", "Tether", "Plate", "ModalBody", "FlexData",
]
