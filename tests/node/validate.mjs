// Khronos glTF-Validator on gtex's GLB exports.
// Usage: node validate.mjs FILE...
// Ignores exactly the two codes the validator raises for every spec-valid KHR_gaussian_splatting
// file (it knows neither the extension nor its colon attribute names); anything else, error or
// warning, fails.
import { createRequire } from "node:module";
import { readFileSync } from "node:fs";
const require = createRequire(import.meta.url);
const validator = require("gltf-validator");

const files = process.argv.slice(2);
const ignored = ["MESH_PRIMITIVE_INVALID_ATTRIBUTE", "UNSUPPORTED_EXTENSION"];
let bad = 0;
for (const f of files) {
  const report = await validator.validateBytes(new Uint8Array(readFileSync(f)), { maxIssues: 100, ignoredIssues: ignored });
  const n = report.issues.numErrors + report.issues.numWarnings;
  const codes = report.issues.messages.filter((m) => m.severity <= 1).map((m) => `${m.code} ${m.pointer ?? ""}`);
  if (n > 0) {
    bad++;
    console.log(`FAIL ${f}: ${n} errors+warnings ${codes.join(", ")}`);
  } else {
    console.log(`ok   ${f}: 0 errors, 0 warnings`);
  }
}
// The validator must still catch real faults: the first file with its OPACITY accessor claiming one
// element more than the buffer holds (unequal counts, a read past the view) must fail.
if (files.length > 0) {
  const buf = readFileSync(files[0]);
  const jsonLen = buf.readUInt32LE(12);
  const doc = JSON.parse(buf.subarray(20, 20 + jsonLen).toString("utf8"));
  const prim = doc.meshes[0].primitives[0];
  doc.accessors[prim.attributes["KHR_gaussian_splatting:OPACITY"]].count += 1;
  let js = Buffer.from(JSON.stringify(doc), "utf8");
  js = Buffer.concat([js, Buffer.alloc((4 - (js.length % 4)) % 4, 0x20)]);
  const rest = buf.subarray(20 + jsonLen);
  const head = Buffer.alloc(20);
  head.write("glTF", 0);
  head.writeUInt32LE(2, 4);
  head.writeUInt32LE(20 + js.length + rest.length, 8);
  head.writeUInt32LE(js.length, 12);
  head.write("JSON", 16);
  const broken = Buffer.concat([head, js, rest]);
  const report = await validator.validateBytes(new Uint8Array(broken), { maxIssues: 100, ignoredIssues: ignored });
  if (report.issues.numErrors === 0) {
    bad++;
    console.log("FAIL deliberately broken file (OPACITY count + 1) passed the validator");
  } else {
    console.log(`ok   deliberately broken file fails: ${report.issues.messages.filter((m) => m.severity === 0).map((m) => m.code).join(", ")}`);
  }
}
console.log(`${files.length + 1 - bad} passed, ${bad} failed`);
process.exit(bad ? 1 : 0);
