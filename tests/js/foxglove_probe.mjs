// A Foxglove WebSocket client for the tests: Foxglove's own @foxglove/ws-protocol client
// (npm, pinned in package-lock.json), over the `ws` package, decoding protobuf channels with
// protobufjs from the schema the server advertises (a FileDescriptorSet) and JSON channels
// with JSON.parse. Nothing here knows redlink's message layouts.
//
//   node foxglove_probe.mjs URL [--count N] [--timeout S] [--topics T1,T2] [--seek-ns NS]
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

// The Foxglove SDK's server speaks the protocol under the subprotocol name
// "foxglove.sdk.v1" (the same messages as "foxglove.websocket.v1"); the client accepts
// whichever the socket negotiated.
const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });

const out = { serverInfo: null, channels: [], messages: {}, times: [], errors: [] };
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

function complete() {
  if (decoders.size === 0) return false;
  for (const { topic } of decoders.values()) {
    if ((out.messages[topic] || []).length < count) return false;
  }
  return true;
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
  if (list.length >= count) return;
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  list.push({ logTime: Number(timestamp), receiveTime: Date.now(), data: d.decode(bytes) });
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
