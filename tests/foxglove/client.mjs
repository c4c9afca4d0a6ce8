// A real Foxglove WebSocket client (@foxglove/ws-protocol over ws), for tests/test_foxglove.py.
//
//   node client.mjs listen ws://127.0.0.1:PORT SECONDS PER_CHANNEL [TOPIC...]
//     connects with the subprotocol the foxglove-sdk server speaks (foxglove.sdk.v1), subscribes
//     to every channel it advertises, and after SECONDS (or as soon as each TOPIC has
//     PER_CHANNEL messages) prints one JSON object: the server's name, the channels (topic,
//     encoding, schemaName, schemaEncoding, schema), per topic the message count and the first
//     PER_CHANNEL messages (logTime in ns as a string, data in base64), and whether every TOPIC
//     got its messages (complete). Exits 1 on an error or a close before the end.
//   node client.mjs schemas NAME...
//     prints {NAME: JSON Schema} of Foxglove's own schemas (@foxglove/schemas), e.g. FrameTransforms.

import wsProtocol from "@foxglove/ws-protocol"; // CommonJS: its default export holds FoxgloveClient
import { WebSocket } from "ws";
import * as foxgloveSchemas from "@foxglove/schemas/jsonschema.js";

const { FoxgloveClient } = wsProtocol;

const SUBPROTOCOL = "foxglove.sdk.v1"; // the ws-protocol default (foxglove.websocket.v1) is refused by the SDK's server

function schemas(names) {
  const out = {};
  for (const name of names) {
    const s = foxgloveSchemas[name];
    if (s === undefined) {
      console.error(`@foxglove/schemas has no JSON schema named ${name}`);
      process.exit(2);
    }
    out[name] = s;
  }
  process.stdout.write(JSON.stringify(out) + "\n");
}

function listen(url, seconds, perChannel, wanted) {
  const client = new FoxgloveClient({ ws: new WebSocket(url, [SUBPROTOCOL]) });
  const channels = new Map(); // channel id -> advertised channel
  const bySubscription = new Map(); // subscription id -> topic
  const counts = {};
  const samples = {};
  let serverName = null;
  let finished = false;

  const finish = (code, error) => {
    if (finished) return;
    finished = true;
    clearTimeout(timer);
    const out = {
      server: serverName,
      channels: [...channels.values()].map((c) => ({
        topic: c.topic, encoding: c.encoding, schemaName: c.schemaName, schemaEncoding: c.schemaEncoding ?? null, schema: c.schema,
      })),
      counts,
      samples,
      complete: wanted.every((t) => (samples[t]?.length ?? 0) >= perChannel),
    };
    if (error) out.error = String(error);
    try { client.close(); } catch { /* already closed */ }
    // a pipe is written asynchronously: exit once the whole report is out
    process.stdout.write(JSON.stringify(out) + "\n", () => process.exit(code));
  };
  const timer = setTimeout(() => finish(0), seconds * 1000);

  client.on("serverInfo", (info) => { serverName = info.name; });
  client.on("advertise", (list) => {
    for (const c of list) {
      channels.set(c.id, c);
      bySubscription.set(client.subscribe(c.id), c.topic);
    }
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const topic = bySubscription.get(subscriptionId);
    counts[topic] = (counts[topic] ?? 0) + 1;
    const kept = (samples[topic] ??= []);
    if (kept.length < perChannel) {
      const bytes = Buffer.from(data.buffer, data.byteOffset, data.byteLength);
      kept.push({ logTime: String(timestamp), data: bytes.toString("base64") });
    }
    if (wanted.every((t) => (samples[t]?.length ?? 0) >= perChannel)) finish(0);
  });
  client.on("error", (e) => finish(1, e?.message ?? e));
  client.on("close", (e) => finish(1, `closed by the server (code ${e?.code})`));
}

const [mode, ...rest] = process.argv.slice(2);
if (mode === "schemas") {
  schemas(rest);
} else if (mode === "listen" && rest.length >= 3) {
  listen(rest[0], Number(rest[1]), Number(rest[2]), rest.slice(3));
} else {
  console.error("usage: node client.mjs listen ws://HOST:PORT SECONDS PER_CHANNEL [TOPIC...] | node client.mjs schemas NAME...");
  process.exit(2);
}
