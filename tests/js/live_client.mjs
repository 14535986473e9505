// An independent live-view client: @foxglove/ws-protocol's FoxgloveClient over the `ws` package.
// Connects to URL (waiting until the server is up), subscribes to every channel it advertises,
// decodes every message by its channel's advertised schema (JSON
// Schema with ajv, protobuf with protobufjs from the advertised FileDescriptorSet) for SECONDS
// or until the session's closing event (/events stop, interrupted or fault) and half a second,
// and prints what it saw as one JSON object: the channels, and per topic the message count, the
// first and last log time (ns), how many failed to decode or validate, and the last message.
//
//   node live_client.mjs URL SECONDS [read|stall]
//
// "stall": subscribe, then, half a second after the first message, stop reading the socket (a
// frozen viewer): the server must drop this client's messages, not slow the session down.
import wsProtocol from "@foxglove/ws-protocol";
import Ajv from "ajv";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const [url, secondsArg, mode = "read"] = process.argv.slice(2);
const seconds = Number(secondsArg);
const ajv = new Ajv({ strict: false, allErrors: true });
const text = new TextDecoder();

function decoderFor(channel) {
  if (channel.encoding === "json" && channel.schemaEncoding === "jsonschema") {
    const validate = ajv.compile(JSON.parse(channel.schema));
    return (bytes) => {
      const msg = JSON.parse(text.decode(bytes));
      if (!validate(msg)) throw new Error(ajv.errorsText(validate.errors));
      return msg;
    };
  }
  if (channel.encoding === "protobuf" && channel.schemaEncoding === "protobuf") {
    const set = descriptor.FileDescriptorSet.decode(Buffer.from(channel.schema, "base64"));
    const type = protobuf.Root.fromDescriptor(set).lookupType(channel.schemaName);
    return (bytes) => type.toObject(type.decode(bytes), { longs: Number, defaults: true });
  }
  throw new Error(`no decoder for ${channel.encoding} / ${channel.schemaEncoding}`);
}

// The foxglove-sdk server speaks the ws-protocol under the subprotocol name "foxglove.sdk.v1";
// the package's client parses that wire format and offers its older name too.
const SUBPROTOCOLS = ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL];

// Connect, retrying while nothing listens yet (the command is starting), for a minute at most.
// Each attempt's client is attached at once, before any message can arrive unheard.
const deadline = Date.now() + 60_000;
let ws;
let client;
function connect(attach) {
  ws = new WebSocket(url, SUBPROTOCOLS);
  client = new FoxgloveClient({ ws });
  ws.once("error", (err) => {
    if (err.code === "ECONNREFUSED" && Date.now() < deadline) setTimeout(() => connect(attach), 100);
    else {
      console.error(String(err));
      process.exit(1);
    }
  });
  attach(client);
}
const channels = {};
const byId = new Map();
const seen = {};
let stalled = false;
let serverInfo = null;
const errors = [];
function attach(client) {
  client.on("serverInfo", (info) => {
    serverInfo = { name: info.name, capabilities: info.capabilities };
  });
  client.on("error", (e) => errors.push(String(e)));

  client.on("advertise", (list) => {
    for (const ch of list) {
      channels[ch.topic] = {
        id: ch.id,
        encoding: ch.encoding,
        schemaName: ch.schemaName,
        schemaEncoding: ch.schemaEncoding,
      };
      let decode;
      let error = null;
      try {
        decode = decoderFor(ch);
      } catch (e) {
        error = String(e);
      }
      const subId = client.subscribe(ch.id);
      byId.set(subId, { topic: ch.topic, decode });
      seen[ch.topic] = { count: 0, first_ns: null, last_ns: null, bad: 0, error, last: null };
    }
  });

  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const sub = byId.get(subscriptionId);
    if (sub === undefined) return;
    const s = seen[sub.topic];
    if (mode === "stall" && !stalled) {
      stalled = true;
      setTimeout(() => ws._socket.pause(), 500); // the kernel's buffers fill, then the server's
    }
    s.count += 1;
    const t = Number(timestamp);
    if (s.first_ns === null) s.first_ns = t;
    s.last_ns = t;
    try {
      s.last = sub.decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
    } catch (e) {
      s.bad += 1;
      s.error = String(e);
    }
    if (sub.topic === "/events" && ["stop", "interrupted", "fault"].includes(s.last?.kind)) {
      setTimeout(finish, 500); // the session has ended: what follows is its last few messages
    }
  });
}
connect(attach);

let finishing = false;
function finish() {
  if (finishing) return;
  finishing = true;
  console.log(JSON.stringify({ url, mode, stalled, serverInfo, errors, channels, seen }));
  if (stalled) ws.terminate(); // a frozen viewer does not say goodbye
  else ws.close();
  setTimeout(() => process.exit(0), 200);
}
setTimeout(finish, seconds * 1000);
