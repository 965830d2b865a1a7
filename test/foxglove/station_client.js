// A Foxglove WebSocket client (the protocol's own library, @foxglove/ws-protocol) that
// plays a station user: it watches, tunes, refuses a bad gain, holds, and misbehaves.
// Usage: node station_client.js ws://127.0.0.1:PORT PLAN.json RESULT.json
"use strict";
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const url = process.argv[2];
const fs = require("fs");
const plan = JSON.parse(fs.readFileSync(process.argv[3], "utf8"));
// a file, not stdout: a pipe would cut a long line at process.exit
const done = (code) => { fs.writeFileSync(process.argv[4], JSON.stringify(result));
  process.exit(code); };
const result = { messages: {}, statuses: [], parameters: {}, services: [], errors: [] };
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const decoder = new TextDecoder();
// the protocol's name since foxglove-sdk took it over; the library's constant is the old
// one ("foxglove.websocket.v1"), which foxglove-sdk's server no longer accepts
const SUBPROTOCOL = "foxglove.sdk.v1";

function connect() {
  return new FoxgloveClient({
    ws: new WebSocket(url, [SUBPROTOCOL]),
  });
}

async function waitFor(check, ms, what) {
  const end = Date.now() + ms;
  while (Date.now() < end) {
    if (check()) return true;
    await sleep(20);
  }
  result.errors.push(`timed out waiting for ${what}`);
  return false;
}

async function main() {
  const client = connect();
  const channels = {};
  const services = {};
  const subscriptions = {};
  const responses = {};
  client.on("error", (e) => result.errors.push(`error: ${e.message || e}`));
  client.on("advertise", (list) => { for (const c of list) channels[c.topic] = c; });
  client.on("advertiseServices", (list) => { for (const s of list) services[s.name] = s; });
  client.on("status", (s) => result.statuses.push({ level: s.level, message: s.message }));
  client.on("parameterValues", (e) => {
    for (const p of e.parameters) result.parameters[p.name] = p.value;
  });
  client.on("message", (e) => {
    const topic = subscriptions[e.subscriptionId];
    const text = decoder.decode(e.data);
    (result.messages[topic] = result.messages[topic] || []).push(JSON.parse(text));
  });
  client.on("serviceCallResponse", (r) => {
    responses[r.callId] = JSON.parse(decoder.decode(r.data));
  });
  client.on("serviceCallFailure", (r) => { responses[r.callId] = { failure: r.message }; });

  await waitFor(() => plan.topics.every((t) => channels[t]), 20000, "the channels");
  for (const t of plan.topics) {
    if (channels[t]) subscriptions[client.subscribe(channels[t].id)] = t;
  }
  await waitFor(() => plan.topics.every((t) => (result.messages[t] || []).length >= 5),
    30000, "messages on every channel");
  client.getParameters([], "all");
  await waitFor(() => Object.keys(result.parameters).length > 10, 10000, "parameters");
  result.parameters_before = { ...result.parameters };

  // a good set, then a bad one: the controller's own validation answers
  for (const [name, value] of plan.sets) {
    client.setParameters([{ name, value }], `set-${name}`);
    await sleep(1500);
    result[`after ${name}=${value}`] = result.parameters[name];
  }

  // another client that sends garbage, and one that vanishes mid-stream
  const rude = new WebSocket(url, [SUBPROTOCOL]);
  rude.on("error", () => {});
  await new Promise((r) => rude.on("open", r));
  rude.send("this is not json{");
  rude.send(JSON.stringify({ op: "subscribe", subscriptions: "nonsense" }));
  rude.send(Buffer.from([0xff, 0x01, 0x02]));
  const vanishing = connect();
  vanishing.on("advertise", (list) => {
    for (const c of list) if (c.topic === plan.topics[0]) vanishing.subscribe(c.id);
  });
  await sleep(500);
  vanishing.close();
  rude.terminate();
  const before = (result.messages[plan.topics[0]] || []).length;
  await sleep(1000);
  result.served_on = (result.messages[plan.topics[0]] || []).length > before;

  // a service: hold
  await waitFor(() => services[plan.service], 5000, `service ${plan.service}`);
  if (services[plan.service]) {
    client.sendServiceCallRequest({ serviceId: services[plan.service].id, callId: 7,
      encoding: "json", data: new TextEncoder().encode("{}") });
    await waitFor(() => responses[7], 10000, "the service's answer");
    result.services.push(responses[7]);
    await sleep(500);
  }
  client.close();
  done(0);
}

main().catch((e) => { result.errors.push(String(e)); done(1); });
