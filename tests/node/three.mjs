// three.js r187's GLTFLoader + GLTFGaussianSplatLoaderExtension, headless in Node, on gtex's GLB
// exports. Usage: node three.mjs NODE_DIR FILE.glb EXPECT.json ...  (EXPECT = `gtex info --json`)
import { readFileSync } from "node:fs";
import { pathToFileURL } from "node:url";

const [nodeDir, ...pairs] = process.argv.slice(2);
const mod = (p) => import(pathToFileURL(`${nodeDir}/node_modules/three/examples/jsm/${p}`).href);
const { GLTFLoader } = await mod("loaders/GLTFLoader.js");
const { GLTFGaussianSplatLoaderExtension } = await mod("loaders/GLTFGaussianSplatLoaderExtension.js");
const THREE = await import(pathToFileURL(`${nodeDir}/node_modules/three/build/three.module.js`).href);

let bad = 0, good = 0;
for (let k = 0; k < pairs.length; k += 2) {
  const [file, expectFile] = [pairs[k], pairs[k + 1]];
  const expect = JSON.parse(readFileSync(expectFile, "utf8"));
  const buf = readFileSync(file);
  const loader = new GLTFLoader();
  loader.register((parser) => new GLTFGaussianSplatLoaderExtension(parser));
  try {
    const gltf = await loader.parseAsync(buf.buffer.slice(buf.byteOffset, buf.byteOffset + buf.byteLength), "");
    const splats = [];
    gltf.scene.traverse((o) => { if (o.isGaussianSplat) splats.push(o); });
    if (splats.length !== 1) throw new Error(`${splats.length} splat objects`);
    const g = splats[0].splatGeometry;
    const count = g.getAttribute("position").count;
    if (count !== expect.count) throw new Error(`count ${count}, gtex wrote ${expect.count}`);
    // A quantized file's splat node scales its positions and Gaussians (KHR_mesh_quantization):
    // the covariance in the world is the stored one times that scale squared.
    gltf.scene.updateMatrixWorld(true);
    const ws = new THREE.Vector3();
    splats[0].matrixWorld.decompose(new THREE.Vector3(), new THREE.Quaternion(), ws);
    const cov = Array.from(g.getAttribute("covariance").array.slice(0, 6)).map((v) => v * ws.x * ws.x);
    const want = expect.first_splat.covariance;
    const tol = 1e-5 * Math.max(...want.map(Math.abs)) + 1e-12;
    cov.forEach((v, i) => { if (Math.abs(v - want[i]) > tol) throw new Error(`covariance[${i}] ${v} vs ${want[i]}`); });
    const col = Array.from(g.getAttribute("color").array.slice(0, 4));
    const wantCol = expect.first_splat.color_rgba8;
    col.forEach((v, i) => { if (Math.abs(v - wantCol[i]) > 1) throw new Error(`colour[${i}] ${v} vs ${wantCol[i]}`); });
    good++;
    console.log(`ok   ${file}: ${count} splats, first covariance and colour match`);
  } catch (e) {
    bad++;
    console.log(`FAIL ${file}: ${e.message}`);
  }
}
console.log(`${good} passed, ${bad} failed`);
process.exit(bad ? 1 : 0);
