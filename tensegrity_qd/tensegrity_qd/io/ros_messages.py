"""Trial records, elites and archive statistics as tensegrity_msgs messages (needs the ROS msgs).

The ROS-free inverse (a decoded TrialRecord dict back to a record) is
:func:`tensegrity_qd.io.messages.record_from_message_dict`.
"""

from __future__ import annotations

from typing import Any

from tensegrity_msgs.msg import ArchiveStatus, Elite, TrialRecord
from tensegrity_qd.core import Archive, EliteEntry, TrialRecordData
from tensegrity_qd.core.records import MESSAGE_STAMPS, record_message_fields
from tensegrity_qd.io.stamps import to_stamp


def record_to_msg(record: TrialRecordData, now: Any) -> TrialRecord:
    """TrialRecordData -> tensegrity_msgs/TrialRecord (behavior.start/end: first/last frame)."""
    msg = TrialRecord()
    msg.header.stamp = now
    fields = record_message_fields(record)
    for key, value in fields.pop("behavior").items():
        setattr(msg.behavior, key, to_stamp(value) if key in MESSAGE_STAMPS else value)
    for key, value in fields.items():
        setattr(msg, key, to_stamp(value) if key in MESSAGE_STAMPS else value)
    return msg


def elite_to_msg(elite: EliteEntry) -> Elite:
    """EliteEntry -> tensegrity_msgs/Elite."""
    msg = Elite()
    msg.bin = int(elite.bin)
    msg.bin_index = [int(v) for v in elite.bin_index]
    msg.parameters = list(elite.parameters)
    msg.behavior.dx, msg.behavior.dy, msg.behavior.dpsi = elite.dx, elite.dy, elite.dpsi
    msg.fitness = float(elite.fitness)
    msg.trial_id = int(elite.trial_id)
    return msg


def status_to_msg(experiment_id: str, arm: str, archive: Archive, now: Any) -> ArchiveStatus:
    """Archive statistics -> tensegrity_msgs/ArchiveStatus."""
    stats = archive.stats
    msg = ArchiveStatus()
    msg.header.stamp = now
    msg.experiment_id, msg.arm = experiment_id, arm
    msg.trials, msg.elites, msg.cells = stats.trials, stats.elites, stats.cells
    msg.coverage, msg.qd_score = float(stats.coverage), float(stats.qd_score)
    msg.fitness_max, msg.fitness_mean = float(stats.fitness_max), float(stats.fitness_mean)
    return msg
