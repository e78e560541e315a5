"""A raw Foxglove WebSocket client (subprotocol ``foxglove.sdk.v1``) for the live-view tests.

    python raw_client.py URL OUT_JSON SECONDS

Subscribes to every channel the moment its advertise arrives (one subscribe message per
channel, as @foxglove/ws-protocol does): the quickest a client can be, so it meets the SDK's
advertise race (live_view_node) as often as any. Writes, per topic, the messages received and
every status message the server sent.
"""

from __future__ import annotations

import asyncio
import json
import struct
import sys
from pathlib import Path

import websockets


async def main(url: str, out: Path, seconds: float) -> None:
    for _ in range(200):
        try:
            ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1"])
            break
        except OSError:
            await asyncio.sleep(0.1)
    else:
        raise SystemExit(f"cannot connect to {url}")
    topic_of: dict[int, str] = {}  # subscription id -> topic
    counts: dict[str, int] = {}
    statuses: list[str] = []
    adverts: dict[str, list[int]] = {}
    next_id = 0
    loop = asyncio.get_running_loop()
    end = loop.time() + seconds
    try:
        while (left := end - loop.time()) > 0:
            try:
                message = await asyncio.wait_for(ws.recv(), timeout=left)
            except (TimeoutError, websockets.ConnectionClosed):
                break
            if isinstance(message, bytes):
                if message[0] == 1:  # message data: opcode, subscription id, log time, payload
                    (sub_id,) = struct.unpack_from("<I", message, 1)
                    topic = topic_of.get(sub_id)
                    if topic is not None:
                        counts[topic] = counts.get(topic, 0) + 1
                continue
            msg = json.loads(message)
            if msg.get("op") == "advertise":
                for channel in msg["channels"]:
                    adverts.setdefault(channel["topic"], []).append(int(channel["id"]))
                    topic_of[next_id] = channel["topic"]
                    sub = {"id": next_id, "channelId": channel["id"]}
                    next_id += 1
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
            elif msg.get("op") == "status":
                statuses.append(str(msg.get("message")))
    finally:
        await ws.close()
    out.write_text(json.dumps({"counts": counts, "statuses": statuses, "adverts": adverts}))


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], Path(sys.argv[2]), float(sys.argv[3])))
