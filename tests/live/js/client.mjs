// Reference Foxglove WebSocket protocol client for the live_view tests.
//
//   node client.mjs --url ws://127.0.0.1:8765 --topics /qd/trial,/mocap/rigid_bodies --out FILE
//                   [--seconds N] [--abuse] [--all]
//
// Connects with @foxglove/ws-protocol's FoxgloveClient (offering the subprotocols
// "foxglove.websocket.v1" and "foxglove.sdk.v1": foxglove-sdk 0.30 accepts only the latter),
// subscribes to the wanted topics as soon as they are advertised, decodes every message's CDR
// with the advertised ros2msg schema (@foxglove/rosmsg + @foxglove/rosmsg2-serialization), and
// writes one JSON line per event to FILE: {"event":"advertise",...}, {"event":"message","topic",
// "log_time","message"}. Runs until --seconds elapse or SIGTERM/SIGINT. --all subscribes to
// every channel; --quiet-messages (with --all) counts messages instead of writing each one.
//
// --abuse: before subscribing, sends garbage (invalid JSON, an unknown op, a subscribe to an
// unknown channel, random binary), then opens and kills a second connection mid-stream, and
// logs {"event":"abuse_done"}; the server must carry on serving this client.
import wsProtocol from "@foxglove/ws-protocol";
import rosmsg from "@foxglove/rosmsg";
import rosmsg2 from "@foxglove/rosmsg2-serialization";
import WebSocket from "ws";
import fs from "node:fs";

const { FoxgloveClient } = wsProtocol;
const { parse } = rosmsg;
const { MessageReader } = rosmsg2;
const SUBPROTOCOLS = [FoxgloveClient.SUPPORTED_SUBPROTOCOL, "foxglove.sdk.v1"];

function args(argv) {
  const out = { topics: [], seconds: 0, abuse: false, all: false };
  for (let i = 2; i < argv.length; i++) {
    const a = argv[i];
    if (a === "--url") out.url = argv[++i];
    else if (a === "--topics") out.topics = argv[++i].split(",").filter(Boolean);
    else if (a === "--out") out.out = argv[++i];
    else if (a === "--seconds") out.seconds = Number(argv[++i]);
    else if (a === "--abuse") out.abuse = true;
    else if (a === "--all") out.all = true;
    else if (a === "--quiet-messages") out.quiet = true;
    else throw new Error(`unknown argument ${a}`);
  }
  if (!out.url || !out.out) throw new Error("--url and --out are required");
  return out;
}

function plain(value) {
  if (typeof value === "bigint") return value.toString();
  if (ArrayBuffer.isView(value)) return Array.from(value, (v) => plain(v));
  if (Array.isArray(value)) return value.map(plain);
  if (value && typeof value === "object") {
    const o = {};
    for (const [k, v] of Object.entries(value)) o[k] = plain(v);
    return o;
  }
  if (typeof value === "number" && !Number.isFinite(value)) return String(value);
  return value;
}

const opts = args(process.argv);
const fd = fs.openSync(opts.out, "w");
const emit = (obj) => fs.writeSync(fd, JSON.stringify(obj) + "\n");
const wanted = new Set(opts.topics);
const readers = new Map(); // subscription id -> {topic, reader}
const subscribedTopics = new Set();
const counts = new Map(); // topic -> decoded messages (--quiet-messages)

function abuse(rawSocket) {
  rawSocket.send("this is not json");
  rawSocket.send(JSON.stringify({ op: "noSuchOp" }));
  rawSocket.send(JSON.stringify({ op: "subscribe", subscriptions: [{ id: 777, channelId: 987654 }] }));
  rawSocket.send(Buffer.from([0xde, 0xad, 0xbe, 0xef, 0x01, 0x02, 0x03]));
  // A second client that subscribes to everything and is killed mid-stream.
  const victim = new WebSocket(opts.url, SUBPROTOCOLS);
  let killed = false;
  victim.on("message", (data) => {
    const text = data.toString();
    if (!killed && text.startsWith("{") && text.includes('"advertise"')) {
      killed = true;
      const msg = JSON.parse(text);
      const subs = msg.channels.map((c, i) => ({ id: 1000 + i, channelId: c.id }));
      victim.send(JSON.stringify({ op: "subscribe", subscriptions: subs }));
      setTimeout(() => {
        victim.terminate();
        emit({ event: "abuse_done", t: Date.now() });
      }, 1500);
    }
  });
  victim.on("error", (e) => emit({ event: "victim_error", error: String(e) }));
}

function start() {
  const ws = new WebSocket(opts.url, SUBPROTOCOLS);
  const client = new FoxgloveClient({ ws });
  let opened = false;
  client.on("open", () => {
    opened = true;
    emit({ event: "open", protocol: ws.protocol });
    if (opts.abuse) abuse(ws);
  });
  client.on("error", (e) => emit({ event: "error", error: String(e) }));
  client.on("close", () => {
    emit({ event: "close" });
    // The server may not be up yet: retry for a minute before the first connection.
    if (!opened && Date.now() - startedAt < 60000) setTimeout(() => (current = start()), 500);
  });
  client.on("serverInfo", (info) =>
    emit({ event: "serverInfo", name: info.name, capabilities: info.capabilities }),
  );
  client.on("status", (s) => emit({ event: "status", level: s.level, message: s.message }));
  client.on("unadvertise", (ids) => {
    for (const [subId, entry] of readers) {
      if (ids.includes(entry.channelId)) {
        readers.delete(subId);
        subscribedTopics.delete(entry.topic);
        emit({ event: "unadvertise", topic: entry.topic });
      }
    }
  });
  client.on("advertise", (channels) => {
    for (const ch of channels) {
      emit({
        event: "advertise",
        id: ch.id,
        topic: ch.topic,
        encoding: ch.encoding,
        schemaName: ch.schemaName,
        schemaEncoding: ch.schemaEncoding,
        schema: ch.schema,
      });
      if (!(opts.all || wanted.has(ch.topic)) || subscribedTopics.has(ch.topic)) continue;
      let reader;
      try {
        reader = new MessageReader(parse(ch.schema, { ros2: true }));
      } catch (e) {
        emit({ event: "schema_error", topic: ch.topic, error: String(e) });
        continue;
      }
      const id = client.subscribe(ch.id);
      readers.set(id, { topic: ch.topic, reader, channelId: ch.id });
      subscribedTopics.add(ch.topic);
      emit({ event: "subscribed", topic: ch.topic });
    }
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const entry = readers.get(subscriptionId);
    if (!entry) return;
    const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
    let message;
    try {
      message = entry.reader.readMessage(bytes);
    } catch (e) {
      emit({ event: "decode_error", topic: entry.topic, error: String(e) });
      return;
    }
    if (opts.quiet) {
      counts.set(entry.topic, (counts.get(entry.topic) ?? 0) + 1);
      return;
    }
    emit({ event: "message", topic: entry.topic, log_time: timestamp.toString(), t: Date.now(),
           message: plain(message) });
  });
  return client;
}

const startedAt = Date.now();
let current = start();
const stop = () => {
  if (opts.quiet) emit({ event: "counts", counts: Object.fromEntries(counts) });
  try {
    current.close();
  } catch {
    // already closed
  }
  fs.closeSync(fd);
  process.exit(0);
};
process.on("SIGTERM", stop);
process.on("SIGINT", stop);
if (opts.seconds > 0) setTimeout(stop, opts.seconds * 1000);
