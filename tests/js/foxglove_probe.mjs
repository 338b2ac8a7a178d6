// A Foxglove WebSocket client for the tests: Foxglove's own @foxglove/ws-protocol client
// (npm, pinned in package-lock.json), over the `ws` package, decoding protobuf channels with
// protobufjs from the schema the server advertises (a FileDescriptorSet) and JSON channels
// with JSON.parse. Nothing here knows redlink's message layouts.
//
//   node foxglove_probe.mjs URL [--count N] [--timeout S] [--topics T1,T2]
//                              [--pause-after N --pause-ms MS --seek-ns NS]
//
// Playback control (a bag served with the PlaybackControl capability): after N messages on
// the first subscribed channel it sends a PlaybackControlRequest "pause" (request id
// "pause-1"), MS ms later a "play" with a seek to NS (absolute ns, request id "seek-1"),
// then collects N more messages on every channel after the server's answer to the seek. The requests are the protocol's binary
// client message (opcode 3: command u8, speed f32, had_seek u8, seek_time u64, request id
// u32 + UTF-8, little endian), which @foxglove/ws-protocol 0.8.0 (the newest on npm) does
// not have yet: sent on its socket as Foxglove's app sends them. The server's PlaybackState
// answers (binary opcode 5: status u8, current_time u64, speed f32, did_seek u8, request id)
// are read from the same socket and listed in "playback"; every message on the channels is
// kept with its receive time, and "sent" lists the requests with theirs. Messages and answers
// carry "seq", their place in the order of arrival (receive times are whole milliseconds and
// cannot order a frame against an answer of the same millisecond).
//
// Connects, lists the advertised channels, subscribes to every one (or to --topics), and
// collects N decoded messages per channel (default 20). Prints one JSON object on stdout:
//   {serverInfo, channels: [{id, topic, encoding, schemaName, schemaEncoding}],
//    messages: {topic: [{logTime, receiveTime, data}]}, times: [server time ns, ...], errors: [...]}
// Exit codes: 0 done; 3 timed out before every subscribed channel had N messages (the JSON is
// still printed, with what arrived); 4 connection failed.
import wsProtocol from "@foxglove/ws-protocol";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const args = process.argv.slice(2);
const url = args[0];
const opt = (name, dflt) => {
  const i = args.indexOf(name);
  return i >= 0 ? args[i + 1] : dflt;
};
const count = Number(opt("--count", "20"));
const timeoutS = Number(opt("--timeout", "30"));
const wanted = opt("--topics", "") ? new Set(opt("--topics", "").split(",")) : null;
const pauseAfter = Number(opt("--pause-after", "0"));
const pauseMs = Number(opt("--pause-ms", "1000"));
const seekNs = opt("--seek-ns", null);

// The Foxglove SDK's server speaks the protocol under the subprotocol name
// "foxglove.sdk.v1" (the same messages as "foxglove.websocket.v1"); the client accepts
// whichever the socket negotiated.
const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });

const out = { serverInfo: null, channels: [], messages: {}, times: [], errors: [], playback: [], sent: [] };
const decoders = new Map(); // subscription id -> {topic, decode}
const textDecoder = new TextDecoder();

function protobufDecoder(channel) {
  const bytes = Buffer.from(channel.schema, "base64");
  const set = descriptor.FileDescriptorSet.decode(bytes);
  const root = protobuf.Root.fromDescriptor(set);
  const type = root.lookupType(channel.schemaName);
  return (data) =>
    type.toObject(type.decode(data), { longs: Number, enums: String, defaults: true, arrays: true });
}

function decoderFor(channel) {
  if (channel.encoding === "json") return (data) => JSON.parse(textDecoder.decode(data));
  if (channel.encoding === "protobuf") return protobufDecoder(channel);
  throw new Error(`channel ${channel.topic}: encoding ${channel.encoding} not handled by the probe`);
}

let finished = false;
function finish(code) {
  if (finished) return;
  finished = true;
  process.stdout.write(JSON.stringify(out) + "\n", () => {
    try {
      client.close();
    } catch (e) {
      /* already closed */
    }
    process.exit(code);
  });
}

// The control sequence (--pause-after): where it is, and how many messages each channel
// had when the seek was answered (the N more to collect count from there).
let phase = pauseAfter > 0 ? "before" : "none";
const atSeek = {};
let arrived = 0; // arrival order of messages and playback answers

function seekAnswered() {
  for (const { topic } of decoders.values()) atSeek[topic] = out.messages[topic].length;
  phase = "after";
}

function playbackRequest(command, requestId, seek) {
  const id = Buffer.from(requestId, "utf8");
  const buf = Buffer.alloc(1 + 1 + 4 + 1 + 8 + 4 + id.length);
  let o = buf.writeUInt8(3, 0); // opcode: PlaybackControlRequest
  o = buf.writeUInt8(command === "play" ? 0 : 1, o);
  o = buf.writeFloatLE(1.0, o);
  o = buf.writeUInt8(seek === null ? 0 : 1, o);
  o = buf.writeBigUInt64LE(seek === null ? 0n : BigInt(seek), o);
  o = buf.writeUInt32LE(id.length, o);
  id.copy(buf, o);
  ws.send(buf);
  out.sent.push({ requestId, command, seekNs: seek === null ? null : Number(seek), time: Date.now() });
}

ws.on("message", (raw, isBinary) => {
  // The client sets binaryType "arraybuffer" on the socket: raw may be an ArrayBuffer.
  const data = Buffer.from(raw instanceof ArrayBuffer ? new Uint8Array(raw) : raw);
  if (!isBinary || data.length < 19 || data[0] !== 5) return; // PlaybackState
  const idLen = data.readUInt32LE(15);
  out.playback.push({
    status: ["Playing", "Paused", "Buffering", "Ended"][data[1]] || data[1],
    currentTime: Number(data.readBigUInt64LE(2)),
    speed: data.readFloatLE(10),
    didSeek: data[14] !== 0,
    requestId: idLen ? data.toString("utf8", 19, 19 + idLen) : null,
    time: Date.now(),
    seq: arrived++,
  });
  if (phase === "seeking" && out.playback[out.playback.length - 1].requestId === "seek-1") seekAnswered();
});

function complete() {
  if (decoders.size === 0) return false;
  if (phase !== "none" && phase !== "after") return false;
  for (const { topic } of decoders.values()) {
    if ((out.messages[topic] || []).length < count + (atSeek[topic] || 0)) return false;
  }
  return true;
}

function control(firstTopic) {
  if (phase !== "before" || (out.messages[firstTopic] || []).length < pauseAfter) return;
  phase = "paused";
  playbackRequest("pause", "pause-1", null);
  setTimeout(() => {
    phase = "seeking";
    playbackRequest("play", "seek-1", seekNs === null ? null : seekNs);
  }, pauseMs);
}

client.on("serverInfo", (info) => {
  out.serverInfo = info;
});
client.on("time", (event) => {
  if (out.times.length < 1000) out.times.push(Number(event.timestamp));
});
client.on("advertise", (channels) => {
  for (const ch of channels) {
    out.channels.push({
      id: ch.id,
      topic: ch.topic,
      encoding: ch.encoding,
      schemaName: ch.schemaName,
      schemaEncoding: ch.schemaEncoding,
    });
    if (wanted && !wanted.has(ch.topic)) continue;
    const decode = decoderFor(ch);
    const sub = client.subscribe(ch.id);
    decoders.set(sub, { topic: ch.topic, decode });
    out.messages[ch.topic] = [];
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const d = decoders.get(subscriptionId);
  if (!d) return;
  const list = out.messages[d.topic];
  if (phase === "none" && list.length >= count) return;
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  list.push({ logTime: Number(timestamp), receiveTime: Date.now(), seq: arrived++, data: d.decode(bytes) });
  if (phase === "before") control(decoders.values().next().value.topic);
  if (complete()) finish(0);
});
// An error event (e.g. a server message newer than this client knows) is recorded, not
// fatal: the test decides. A socket that cannot connect closes, and that ends the probe.
client.on("error", (err) => {
  const text = err && err.message ? err.message : String(err);
  process.stderr.write(`foxglove_probe: ${text}\n`);
  if (out.errors.length < 100) out.errors.push(text);
});
client.on("close", () => finish(complete() ? 0 : 4));
setTimeout(() => finish(3), timeoutS * 1000);
