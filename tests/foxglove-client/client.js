#!/usr/bin/env node
// A Foxglove WebSocket client for the tests of `wmwatch view`: the Foxglove ecosystem's own
// client (@foxglove/ws-protocol's FoxgloveClient) over the `ws` package, offering the SDK's
// subprotocols. It subscribes to the topics asked for as soon as they are advertised, decodes
// each message by its channel's encoding (JSON, or protobuf through protobufjs from the
// FileDescriptorSet the server advertises) and prints one JSON line per message:
//
//   {"topic": ..., "schemaName": ..., "encoding": ..., "logTime": "<ns>", "message": {...}}
//
// (protobuf `bytes` fields as base64). It exits 0 once every topic has had --count messages,
// 1 on --timeout-s or an error. The last line is {"advertised": [every topic seen]}.
//
//   node client.js --url ws://127.0.0.1:8765 --topic /r1/scores --topic /r1/camera/0
//        [--count N] [--timeout-s S] [--ca FILE]    (--ca: trust this PEM for wss://)
//        [--stall]   (subscribe, and once a message of every topic came never read again: a slow
//                     viewer; runs until killed)

"use strict";

const fs = require("fs");
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");
const protobuf = require("protobufjs");
const { FileDescriptorSet } = require("protobufjs/ext/descriptor");

function parseArgs(argv) {
  const a = { topics: [], count: 1, timeoutS: 60, url: null, ca: null, stall: false };
  for (let i = 0; i < argv.length; i++) {
    const next = () => {
      if (i + 1 >= argv.length) throw new Error(`${argv[i]} needs a value`);
      return argv[++i];
    };
    switch (argv[i]) {
      case "--url": a.url = next(); break;
      case "--topic": a.topics.push(next()); break;
      case "--count": a.count = Number(next()); break;
      case "--timeout-s": a.timeoutS = Number(next()); break;
      case "--ca": a.ca = next(); break;
      case "--stall": a.stall = true; break;
      default: throw new Error(`unknown argument ${argv[i]}`);
    }
  }
  if (!a.url || a.topics.length === 0) throw new Error("--url and at least one --topic are needed");
  return a;
}

const args = parseArgs(process.argv.slice(2));
const options = args.ca ? { ca: fs.readFileSync(args.ca) } : {};
// The SDK's server speaks foxglove.sdk.v1 (the protocol of foxglove.websocket.v1 under its new
// name); the client leaves the subprotocol to the socket.
const ws = new WebSocket(args.url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL], options);
const client = new FoxgloveClient({ ws });

const advertised = new Map(); // channel id -> channel
const subscriptions = new Map(); // subscription id -> { channel, decode }
const counts = new Map(args.topics.map((t) => [t, 0]));
const textDecoder = new TextDecoder();

function out(obj) {
  process.stdout.write(JSON.stringify(obj) + "\n");
}

function finish(code, why) {
  out({ advertised: [...advertised.values()].map((c) => c.topic).sort() });
  if (why) process.stderr.write(`foxglove client: ${why}\n`);
  ws.terminate();
  process.exit(code);
}

function decoderFor(channel) {
  if (channel.encoding === "json") {
    return (bytes) => JSON.parse(textDecoder.decode(bytes));
  }
  if (channel.encoding === "protobuf") {
    const set = FileDescriptorSet.decode(Buffer.from(channel.schema, "base64"));
    const type = protobuf.Root.fromDescriptor(set).lookupType(channel.schemaName);
    return (bytes) =>
      type.toObject(type.decode(bytes), { longs: String, bytes: String, enums: String, defaults: true });
  }
  throw new Error(`channel ${channel.topic}: encoding ${channel.encoding} is not one this client decodes`);
}

const timer = setTimeout(
  () => finish(1, `timed out after ${args.timeoutS} s; messages per topic: ${JSON.stringify([...counts])}`),
  args.timeoutS * 1000,
);
let stalled = false;
if (args.stall) {
  clearTimeout(timer);
  // A paused socket holds the event loop no more: stay until killed.
  setInterval(() => {}, 1000);
}

client.on("error", (e) => finish(1, `error: ${e && e.message ? e.message : e}`));
client.on("close", () => finish(1, "the server closed the connection"));
function subscribeTo(c) {
  const id = client.subscribe(c.id);
  subscriptions.set(id, { channel: c, decode: decoderFor(c) });
  out({ subscribed: c.topic, schemaName: c.schemaName, encoding: c.encoding });
}

client.on("advertise", (channels) => {
  for (const c of channels) {
    advertised.set(c.id, c);
    if (counts.has(c.topic)) subscribeTo(c);
  }
});
// The server (foxglove SDK 0.30) sends a channel's advertisement before it records the channel
// as advertised to this client: a subscription answered that fast (a loaded machine) is refused
// with "Unknown channel ID". Subscribe again, once the server has caught up.
client.on("status", (status) => {
  const m = /Unknown channel ID: (\d+)/.exec((status && status.message) || "");
  if (!m) return;
  const channelId = Number(m[1]);
  for (const [id, sub] of subscriptions) {
    if (sub.channel.id === channelId) subscriptions.delete(id);
  }
  out({ refused: channelId });
  setTimeout(() => {
    const c = advertised.get(channelId);
    if (c && ![...subscriptions.values()].some((s) => s.channel.id === channelId)) subscribeTo(c);
  }, 50);
});
client.on("unadvertise", (ids) => ids.forEach((id) => advertised.delete(id)));
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const sub = subscriptions.get(subscriptionId);
  if (!sub) return;
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  const topic = sub.channel.topic;
  out({
    topic,
    schemaName: sub.channel.schemaName,
    encoding: sub.channel.encoding,
    logTime: timestamp.toString(),
    message: sub.decode(bytes),
  });
  counts.set(topic, counts.get(topic) + 1);
  if (args.stall && !stalled && [...counts.values()].every((n) => n >= 1)) {
    // A message of every topic: the subscriptions hold. Stop reading the socket, as a viewer
    // on a link too slow for what it asked for. The server's queue for this client fills.
    stalled = true;
    ws._socket.pause();
    out({ stalled: true });
  }
  if (!args.stall && [...counts.values()].every((n) => n >= args.count)) finish(0);
});
