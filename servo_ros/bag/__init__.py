"""servo_ros.bag: rosbag2-compatible (Jazzy, MCAP storage) bag writer, reader, recovery.

No rclpy import: messages come in and go out as raw CDR bytes.

>>> from servo_ros.bag import BagWriter, BagReader, info, recover  # doctest: +SKIP
"""

from servo_ros.bag.info import BagInfo, TopicInfo, info
from servo_ros.bag.metadata import BagMetadata, FileInformation, TopicMetadata, read_metadata
from servo_ros.bag.msgdefs import MessageDefinition, message_definition, type_hash
from servo_ros.bag.qos import DURATION_INFINITE_NS, QosProfile
from servo_ros.bag.reader import BagMessage, BagReader, ChannelInfo, TopicData, log_order
from servo_ros.bag.recover import RecoverResult, recover
from servo_ros.bag.writer import BagWriter

__all__ = [
    'DURATION_INFINITE_NS',
    'BagInfo',
    'BagMessage',
    'BagMetadata',
    'BagReader',
    'BagWriter',
    'ChannelInfo',
    'FileInformation',
    'MessageDefinition',
    'QosProfile',
    'RecoverResult',
    'TopicData',
    'TopicInfo',
    'TopicMetadata',
    'info',
    'log_order',
    'message_definition',
    'read_metadata',
    'recover',
    'type_hash',
]
