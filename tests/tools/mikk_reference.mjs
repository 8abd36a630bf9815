// MikkTSpace reference (npm `mikktspace`, the WASM build of the reference code) on raw corners.
// Usage: node mikk_reference.mjs IN.f32 OUT.f32
// IN holds, per triangle corner, 8 float32: position xyz, normal xyz, texcoord uv (v up, as
// MikkTSpace expects). OUT receives 4 float32 per corner: tangent xyz and sign.
import { readFile, writeFile } from "node:fs/promises";
import { createRequire } from "node:module";

const require = createRequire(import.meta.url);
const { generateTangents } = require("mikktspace");

const [input, output] = process.argv.slice(2);
const raw = new Float32Array((await readFile(input)).buffer.slice(0));
const corners = raw.length / 8;
const position = new Float32Array(corners * 3);
const normal = new Float32Array(corners * 3);
const texcoord = new Float32Array(corners * 2);
for (let c = 0; c < corners; c++) {
  position.set(raw.subarray(c * 8, c * 8 + 3), c * 3);
  normal.set(raw.subarray(c * 8 + 3, c * 8 + 6), c * 3);
  texcoord.set(raw.subarray(c * 8 + 6, c * 8 + 8), c * 2);
}
const tangents = generateTangents(position, normal, texcoord);
await writeFile(output, Buffer.from(tangents.buffer, tangents.byteOffset, tangents.byteLength));
