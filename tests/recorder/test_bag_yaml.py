"""The trial bag's YAML from libyaml (bag_io.LibyamlSafeYAML) against rosbags' own ruamel emitter.

A bag written with the libyaml stand-in must hold the same data as one written by rosbags as it
ships: the same messages byte for byte, the same metadata.yaml and channel QoS once parsed, the
same message definitions and hashes (no ROS).
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import pytest
import yaml
from recorder.bagmaker import RBA, rigid_body_array
from rosbags.rosbag2 import Reader, writer
from ruamel.yaml import YAML

from tensegrity_qd.io import bag_io

pytestmark = pytest.mark.skipif(not yaml.__with_libyaml__, reason="PyYAML without libyaml")

ODD = {
    "abort_reason": "driver: 'stop' failed\nat t=3.2 s: # not a comment — ünïcode °",
    "empty": "",
    "numberish": "0",
    "boolish": "true",
    "nullish": "null",
    "json": json.dumps({"a": [1, 2], "b": "x: y"}),
    "long": "RIHS01_" + "7d" * 40,
}


def ruamel_text(data: Any) -> str:
    y = YAML(typ="safe")
    y.default_flow_style = False
    out = io.StringIO()
    y.dump(data, out)
    return out.getvalue()


def libyaml_text(data: Any) -> str:
    y = bag_io.LibyamlSafeYAML(typ="safe")
    out = io.StringIO()
    y.dump(data, out)
    return out.getvalue()


def test_same_data_as_ruamel_for_metadata_like_documents() -> None:
    doc = {"rosbag2_bagfile_information": {"version": 9, "custom_data": dict(ODD),
           "files": [{"path": "x.mcap", "message_count": 3}], "none": None,
           "topics_with_message_count": []}}  # fmt: skip
    ours, theirs = libyaml_text(doc), ruamel_text(doc)
    assert yaml.safe_load(ours) == yaml.safe_load(theirs) == doc
    assert YAML(typ="safe").load(ours) == doc  # the reader bag_io itself uses
    assert "ünïcode" in ours  # unicode as is, as ruamel writes it
    with pytest.raises(ValueError, match="only the safe dumper"):
        bag_io.LibyamlSafeYAML(typ="rt")


def write_bag(path: Path, store: Any) -> Path:
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    big = QosTime(9223372036, 854775807)
    qos = Qos(QosHistory.UNKNOWN, 0, QosReliability.RELIABLE, QosDurability.VOLATILE, big, big,
              QosLiveliness.AUTOMATIC, big, False)  # fmt: skip
    bag = bag_io.TrialBagWriter(path, {"experiment_id": "e", "trial_id": "7", **ODD}, store)
    bag.add_topic("/mocap/rigid_bodies", RBA, [qos])
    bag.add_topic("/qd/trial", "tensegrity_msgs/msg/TrialRecord", [qos, qos])
    for k in range(30):
        raw = store.serialize_cdr(rigid_body_array(store, 1.0 + k * 0.1, k), RBA)
        bag.write("/mocap/rigid_bodies", 1_000_000_000 + k * 100_000_000, raw)
    assert bag.close(bag_io.STATUS_ABORTED, ODD["abort_reason"], {"closed_ns": "5"}) == 30
    return path


def read_all(path: Path) -> dict[str, Any]:
    with Reader(path) as r:
        conns = [(c.topic, c.msgtype, c.msgdef, c.digest, c.ext) for c in r.connections]
        messages = [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]
    return {"connections": conns, "messages": messages,
            "metadata": yaml.safe_load((path / "metadata.yaml").read_text()),
            "sidecar": (path / bag_io.SIDECAR).read_text()}  # fmt: skip


def test_bag_with_libyaml_holds_what_rosbags_writes(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    store = bag_io.typestore()
    assert bag_io.use_libyaml_in_rosbags_writer()
    assert writer.YAML is bag_io.LibyamlSafeYAML  # the fast path is the one bags are written with
    ours = read_all(write_bag(tmp_path / "ours" / "trial_00007", store))
    monkeypatch.setattr(writer, "YAML", YAML)  # rosbags as it ships: ruamel's emitter
    theirs = read_all(write_bag(tmp_path / "theirs" / "trial_00007", store))
    assert ours["messages"] and ours["messages"] == theirs["messages"]
    assert ours["connections"] == theirs["connections"]  # QoS parsed back, definitions, hashes
    assert ours["metadata"] == theirs["metadata"]
    assert ours["metadata"]["rosbag2_bagfile_information"]["custom_data"]["abort_reason"] == (
        ODD["abort_reason"]
    )
    assert ours["sidecar"] == theirs["sidecar"]
    bag = bag_io.read_trial_bag(tmp_path / "ours" / "trial_00007")
    assert bag.metadata["long"] == ODD["long"] and bag.topics["/mocap/rigid_bodies"] == 30


def test_message_definition_cached_as_rosbags_generates_it() -> None:
    store = bag_io.typestore()
    for msgtype in (RBA, "tensegrity_msgs/msg/TrialRecord", "rosgraph_msgs/msg/Clock"):
        expected = (store.generate_msgdef(msgtype, ros_version=2)[0], store.hash_rihs01(msgtype))
        assert bag_io.message_definition(store, msgtype) == expected
        assert bag_io.message_definition(store, msgtype) == expected  # from the cache
