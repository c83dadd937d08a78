"""CAN protocol core for the exoskeleton motors: specs, codecs, protocol registry, emulator.

Pure Python (stdlib; python-can only in :func:`exo_ros.canbus.protocol.to_message`), no ROS.
"""

from exo_ros.canbus.ak_mit import (
    EncodedCommand,
    MitCommand,
    MitReply,
    MotorError,
    PositionUnwrapper,
    SpecialFrame,
    decode_command,
    decode_reply,
    encode_command,
    encode_reply,
    error_severity,
)
from exo_ros.canbus.errors import (
    CanbusError,
    CodecError,
    MotorFault,
    Severity,
    UnknownModelError,
    UnknownMotorIdError,
    UnknownProtocolError,
)
from exo_ros.canbus.joint_map import JointMotorMap, joint_to_motor_command, motor_to_joint_state
from exo_ros.canbus.protocol import (
    PROTOCOLS,
    VALID_PROTOCOLS,
    CommandFrame,
    Feedback,
    Frame,
    MotorProtocol,
    get_protocol,
    to_message,
)
from exo_ros.canbus.specs import MOTOR_SPECS, VALID_MODELS, MotorSpec, motor_spec

__all__ = [
    "MOTOR_SPECS",
    "PROTOCOLS",
    "VALID_MODELS",
    "VALID_PROTOCOLS",
    "CanbusError",
    "CodecError",
    "CommandFrame",
    "EncodedCommand",
    "Feedback",
    "Frame",
    "JointMotorMap",
    "MitCommand",
    "MitReply",
    "MotorError",
    "MotorFault",
    "MotorProtocol",
    "MotorSpec",
    "PositionUnwrapper",
    "Severity",
    "SpecialFrame",
    "UnknownModelError",
    "UnknownMotorIdError",
    "UnknownProtocolError",
    "decode_command",
    "decode_reply",
    "encode_command",
    "encode_reply",
    "error_severity",
    "get_protocol",
    "joint_to_motor_command",
    "motor_spec",
    "motor_to_joint_state",
    "to_message",
]
