"""Trial records, elites and archive statistics as tensegrity_msgs messages (needs the ROS msgs).

The ROS-free inverse (a decoded TrialRecord dict back to a record) is
:func:`tensegrity_qd.io.messages.record_from_message_dict`.
"""

from __future__ import annotations

from typing import Any

from tensegrity_msgs.msg import ArchiveStatus, Elite, TrialRecord
from tensegrity_qd.core import Archive, EliteEntry, TrialRecordData
from tensegrity_qd.io.stamps import to_stamp


def record_to_msg(record: TrialRecordData, now: Any) -> TrialRecord:
    """TrialRecordData -> tensegrity_msgs/TrialRecord (behavior.start/end: first/last frame)."""
    msg = TrialRecord()
    msg.header.stamp = now
    msg.experiment_id = record.experiment_id
    msg.trial_id = record.trial_id
    msg.protocol = record.protocol
    msg.phase = record.phase
    msg.arm = record.arm
    msg.parameters = list(record.parameters)
    msg.duration = float(record.duration)
    msg.status = int(record.status)
    msg.status_detail = record.status_detail
    msg.behavior.dx, msg.behavior.dy, msg.behavior.dpsi = record.dx, record.dy, record.dpsi
    msg.behavior.tracking_quality = float(record.tracking_quality)
    msg.behavior.frames = int(record.frames)
    msg.behavior.dropped_frames = int(record.dropped_frames)
    msg.behavior.start = to_stamp(record.first_frame)
    msg.behavior.end = to_stamp(record.last_frame)
    msg.fitness = float(record.fitness)
    msg.bin = int(record.bin)
    msg.bin_index = [int(v) for v in record.bin_index]
    msg.out_of_bounds = bool(record.out_of_bounds)
    msg.new_elite = bool(record.new_elite)
    msg.motors_on = to_stamp(record.motors_on)
    msg.motors_off = to_stamp(record.motors_off)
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
