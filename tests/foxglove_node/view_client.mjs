// Reads `percept view` with Foxglove's own client library, @foxglove/ws-protocol's
// FoxgloveClient: node view_client.mjs URL TOPIC... subscribes to each TOPIC, waits for one
// message on each, and prints one JSON line: the server's info, every advertised channel
// and, per topic, its first message (subscription id, timestamp [ns], CDR payload base64).
// Exit status 1 (and a JSON line with "error") after 20 s without them.
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;   // a CommonJS package: no named ESM exports

const [url, ...topics] = process.argv.slice(2);
// The specification's subprotocol and the one foxglove-sdk's server (0.30) accepts, as
// Foxglove's app offers them.
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL, "foxglove.sdk.v1"]);
const client = new FoxgloveClient({ ws });
const result = { serverInfo: null, protocol: null, channels: [], messages: {} };
const subscriptions = new Map();   // subscription id -> topic

const finish = (code, error) => {
  if (error) result.error = String(error);
  process.stdout.write(JSON.stringify(result) + "\n");
  client.close();
  process.exit(code);
};
const timer = setTimeout(() => finish(1, "timed out"), 20000);

client.on("open", () => { result.protocol = ws.protocol; });
client.on("error", (err) => finish(1, err?.message ?? err));
client.on("serverInfo", (info) => { result.serverInfo = info; });
client.on("advertise", (channels) => {
  for (const channel of channels) {
    result.channels.push({ id: channel.id, topic: channel.topic, encoding: channel.encoding,
      schemaName: channel.schemaName, schemaEncoding: channel.schemaEncoding,
      schema: channel.schema });
    if (topics.includes(channel.topic) && ![...subscriptions.values()].includes(channel.topic)) {
      subscriptions.set(client.subscribe(channel.id), channel.topic);
    }
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const topic = subscriptions.get(subscriptionId);
  if (topic === undefined || topic in result.messages) return;
  const bytes = Buffer.from(data.buffer, data.byteOffset, data.byteLength);
  result.messages[topic] = { subscriptionId, timestamp: timestamp.toString(),
    payload: bytes.toString("base64") };
  if (topics.every((t) => t in result.messages)) {
    clearTimeout(timer);
    finish(0);
  }
});
