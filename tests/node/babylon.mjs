// Babylon.js (NullEngine, headless) loads gtex's GLB exports as GaussianSplattingMesh.
// Usage: node babylon.mjs NODE_DIR FILE.glb EXPECT.json ...  (EXPECT = `gtex info --json`)
import { readFileSync } from "node:fs";
import { pathToFileURL } from "node:url";

// Babylon sorts splats in a Web Worker and hands data over through object URLs; neither exists in
// Node, and neither is needed to load the file.
globalThis.Worker = class { constructor() {} postMessage() {} terminate() {} addEventListener() {} removeEventListener() {} };
URL.createObjectURL = () => "blob:gtex";
URL.revokeObjectURL = () => {};

const [nodeDir, ...pairs] = process.argv.slice(2);
const imp = (p) => import(pathToFileURL(`${nodeDir}/node_modules/${p}`).href);
const BABYLON = await imp("@babylonjs/core/index.js");
await imp("@babylonjs/loaders/glTF/index.js");

let good = 0, bad = 0;
for (let k = 0; k < pairs.length; k += 2) {
  const [file, expectFile] = [pairs[k], pairs[k + 1]];
  const expect = JSON.parse(readFileSync(expectFile, "utf8"));
  const engine = new BABYLON.NullEngine();
  const scene = new BABYLON.Scene(engine);
  try {
    const bytes = new Uint8Array(readFileSync(file));
    const result = await BABYLON.LoadAssetContainerAsync(bytes, scene, { pluginExtension: ".glb" });
    const splats = result.meshes.filter((m) => m.getClassName && m.getClassName() === "GaussianSplattingMesh");
    if (splats.length !== 1) throw new Error(`${splats.length} GaussianSplattingMesh objects (${result.meshes.map((m) => m.getClassName()).join(", ")})`);
    const m = splats[0];
    const count = m.splatCount ?? m._splatCount ?? m._vertexCount;
    // Babylon pads its splat buffer to a multiple of 16 (measured: 111 → 112, 2285 → 2288).
    if (count !== Math.ceil(expect.count / 16) * 16) throw new Error(`count ${count}, gtex wrote ${expect.count}`);
    good++;
    console.log(`ok   ${file}: GaussianSplattingMesh with ${count} splats (${expect.count} written)`);
  } catch (e) {
    bad++;
    console.log(`FAIL ${file}: ${e.message}`);
  }
  scene.dispose();
  engine.dispose();
}
console.log(`${good} passed, ${bad} failed`);
process.exit(bad ? 1 : 0);
