// Read an MCAP file with @mcap/core (indexed reader, then the streaming reader) and print a JSON
// summary: topics with message counts, the frame count decoded from the schema's struct layout,
// the metadata names and the attachment names.  Usage: node read_mcap.mjs FILE.mcap
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import zstd from "@foxglove/wasm-zstd";
import { open, readFile } from "node:fs/promises";

const path = process.argv[2];
await zstd.isLoaded;
const decompressHandlers = {
  zstd: (buffer, decompressedSize) => zstd.decompress(buffer, Number(decompressedSize)),
};

const handle = await open(path, "r");
const readable = {
  size: async () => BigInt((await handle.stat()).size),
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    await handle.read(buf, 0, Number(length), Number(offset));
    return buf;
  },
};
const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
const topics = {};
let frames = 0;
let recordSize = 0;
for (const [, ch] of reader.channelsById) {
  const schema = reader.schemasById.get(ch.schemaId);
  if (ch.topic === "/can/frames") {
    recordSize = JSON.parse(new TextDecoder().decode(schema.data)).record_size;
  }
}
let firstId = null;
for await (const msg of reader.readMessages()) {
  const ch = reader.channelsById.get(msg.channelId);
  topics[ch.topic] = (topics[ch.topic] ?? 0) + 1;
  if (ch.topic === "/can/frames") {
    frames += msg.data.byteLength / recordSize;
    if (firstId === null) {
      const dv = new DataView(msg.data.buffer, msg.data.byteOffset, msg.data.byteLength);
      firstId = dv.getUint32(8, true); // arbitration_id at offset 8 (schema layout)
    }
  } else if (ch.messageEncoding === "json") {
    JSON.parse(new TextDecoder().decode(msg.data));
  }
}
const metadata = [];
for await (const m of reader.readMetadata()) metadata.push(m.name);
const attachments = [];
for await (const a of reader.readAttachments()) attachments.push(a.name);
await handle.close();

// the streaming reader validates every record of the file in order
const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
stream.append(await readFile(path));
let records = 0;
let streamedMessages = 0;
for (let rec; (rec = stream.nextRecord()); ) {
  records++;
  if (rec.type === "Message") streamedMessages++;
}
console.log(JSON.stringify({
  topics, frames, firstId, metadata, attachments, records, streamedMessages, done: stream.done(),
  statistics: reader.statistics ? Number(reader.statistics.messageCount) : null,
}));
