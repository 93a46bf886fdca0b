// three.js r187 in a real browser: headless Chromium (Debian's chromium-headless-shell, WebGPU on
// SwiftShader) renders gtex's GLBs with the stock GLTFLoader + GLTFGaussianSplatLoaderExtension +
// WebGPURenderer from fixed OpenCV cameras (`gtex render --print-camera` JSON), into a float render
// target (so no 8-bit blending and no output colour transform: the values the splats composite to),
// and writes each image as a 16-bit PNG for `gtex compare`.
//
// Usage: node three_browser.mjs NODE_DIR OUT_DIR [--gtex BIN [--min-psnr DB]] FILE.glb CAMERA.json [...]
// writes OUT_DIR/<k>.png (k = 0, 1, ...) and prints one line per render. A local server on 127.0.0.1
// (a free port) serves the page, three.js from NODE_DIR and the files; the browser is started with a
// private profile and stopped by its PID when the renders are in (or after a timeout). With --gtex,
// each image is compared (`gtex compare`) with `gtex render --match three` and with the stock
// `gtex render` from the same camera, and a match below --min-psnr (default 40 dB) fails. Exit 0
// when every render came back (and matched).
import { execFileSync, spawn } from "node:child_process";
import { mkdtempSync, readFileSync, rmSync, writeFileSync } from "node:fs";
import { createServer } from "node:http";
import { tmpdir } from "node:os";
import { extname, join, normalize } from "node:path";
import { crc32, deflateSync } from "node:zlib";

const [nodeDir, outDir, ...args] = process.argv.slice(2);
let gtex = null, minPsnr = 40;
const rest = [];
for (let k = 0; k < args.length; k++) {
  if (args[k] === "--gtex") gtex = args[++k];
  else if (args[k] === "--min-psnr") minPsnr = Number(args[++k]);
  else rest.push(args[k]);
}
if (!nodeDir || !outDir || rest.length === 0 || rest.length % 2 !== 0 || !(minPsnr > 0)) {
  console.error("usage: node three_browser.mjs NODE_DIR OUT_DIR [--gtex BIN [--min-psnr DB]] FILE.glb CAMERA.json [FILE.glb CAMERA.json ...]");
  process.exit(2);
}
const jobs = [];
for (let k = 0; k < rest.length; k += 2) jobs.push({ glb: rest[k], cameraFile: rest[k + 1], camera: JSON.parse(readFileSync(rest[k + 1], "utf8")) });

/// The browser's image `k` against gtex's renders of the same file and camera: [match, stock] PSNR.
function compareWithGtex(k) {
  const { glb, cameraFile } = jobs[k];
  const psnr = (variant, extra) => {
    const out = join(outDir, `${k}_gtex_${variant}.exr`);
    execFileSync(gtex, ["render", glb, "--camera-json", cameraFile, ...extra, "-o", out, "-q"]);
    return JSON.parse(execFileSync(gtex, ["compare", out, join(outDir, `${k}.png`), "--json"], { encoding: "utf8" })).psnr;
  };
  return [psnr("three", ["--match", "three"]), psnr("stock", [])];
}
const threeRoot = join(nodeDir, "node_modules", "three");
const browser = process.env.GTEX_CHROMIUM || "chromium-headless-shell";

const page = `<!doctype html><html><head><meta charset="utf-8">
<script type="importmap">{"imports": {"three": "/three/build/three.webgpu.js", "three/webgpu": "/three/build/three.webgpu.js",
"three/tsl": "/three/build/three.tsl.js", "three/addons/": "/three/examples/jsm/"}}</script></head><body>
<script type="module">
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { GLTFGaussianSplatLoaderExtension } from "three/addons/loaders/GLTFGaussianSplatLoaderExtension.js";
const say = (path, body) => fetch(path, { method: "POST", body });
try {
  const jobs = await (await fetch("/jobs.json")).json();
  const renderer = new THREE.WebGPURenderer({ antialias: false });
  await renderer.init();
  say("/log", "backend " + (renderer.backend.isWebGPUBackend ? "WebGPU" : "WebGL2"));
  for (let k = 0; k < jobs.length; k++) {
    const c = jobs[k].camera;
    const W = c.width, H = c.height;
    renderer.setSize(W, H, false);
    const loader = new GLTFLoader();
    loader.register((parser) => new GLTFGaussianSplatLoaderExtension(parser));
    const gltf = await loader.loadAsync("/glb/" + k + ".glb");
    const scene = new THREE.Scene();
    scene.add(gltf.scene);
    // A base mesh unlit in its base colour (mid grey without a glTF material), both sides, as gtex
    // render draws it: the page has no lights, under which three.js's PBR materials would be black.
    gltf.scene.traverse((o) => {
      if (!o.isMesh || o.isGaussianSplat) return;
      const own = gltf.parser.associations.get(o.material);
      const colour = own && own.materials !== undefined && o.material.color ? o.material.color.clone()
        : new THREE.Color().setRGB(0.5, 0.5, 0.5, THREE.LinearSRGBColorSpace);
      o.material = new THREE.MeshBasicMaterial({ color: colour, side: THREE.DoubleSide });
    });
    scene.background = new THREE.Color(0, 0, 0);
    // OpenCV (x right, y down, looking down +z) to three.js (looking down -z, y up): flip y and z.
    const m = c.world_to_camera;
    const w2c = new THREE.Matrix4().set(...m);
    const flip = new THREE.Matrix4().makeScale(1, -1, -1);
    const camera = new THREE.PerspectiveCamera(2 * Math.atan(H / 2 / c.fy) * 180 / Math.PI, W / H, 0.01, 1000);
    camera.matrixAutoUpdate = false;
    camera.matrixWorld.copy(flip.multiply(w2c)).invert();
    camera.matrixWorldInverse.copy(camera.matrixWorld).invert();
    // The principal point may be off centre: shift the projection (in NDC) to put it there.
    camera.updateProjectionMatrix();
    const p = camera.projectionMatrix.elements;
    p[0] = 2 * c.fx / W; p[5] = 2 * c.fy / H;
    p[8] = 1 - 2 * c.cx / W; p[9] = 2 * c.cy / H - 1;
    camera.projectionMatrixInverse.copy(camera.projectionMatrix).invert();
    const rt = new THREE.RenderTarget(W, H, { type: THREE.FloatType, depthBuffer: true });
    renderer.setRenderTarget(rt);
    // A few frames: the splats sort on the GPU as they are drawn.
    for (let f = 0; f < 4; f++) renderer.render(scene, camera);
    const px = await renderer.readRenderTargetPixelsAsync(rt, 0, 0, W, H);
    await say("/result/" + k + "?w=" + W + "&h=" + H + "&origin=" + (renderer.backend.isWebGPUBackend ? "top" : "bottom"), new Float32Array(px).buffer);
    renderer.setRenderTarget(null);
    rt.dispose();
  }
  await say("/done", "");
} catch (e) {
  await say("/error", String(e && e.stack || e));
}
</script></body></html>`;

const types = { ".js": "text/javascript", ".json": "application/json", ".html": "text/html", ".glb": "model/gltf-binary" };

/// A 16-bit RGB PNG of `rgba` (float, rows from the top), values clamped to [0, 1].
function png16(rgba, w, h) {
  const raw = Buffer.alloc(h * (1 + w * 6));
  for (let y = 0; y < h; y++) {
    const row = y * (1 + w * 6);
    raw[row] = 0;
    for (let x = 0; x < w; x++) {
      for (let c = 0; c < 3; c++) {
        const v = Math.round(Math.min(Math.max(rgba[(y * w + x) * 4 + c], 0), 1) * 65535);
        raw.writeUInt16BE(v, row + 1 + x * 6 + c * 2);
      }
    }
  }
  const chunk = (type, data) => {
    const len = Buffer.alloc(4);
    len.writeUInt32BE(data.length);
    const td = Buffer.concat([Buffer.from(type, "ascii"), data]);
    const crc = Buffer.alloc(4);
    crc.writeUInt32BE(crc32(td) >>> 0);
    return Buffer.concat([len, td, crc]);
  };
  const ihdr = Buffer.alloc(13);
  ihdr.writeUInt32BE(w, 0);
  ihdr.writeUInt32BE(h, 4);
  ihdr[8] = 16; ihdr[9] = 2; ihdr[10] = 0; ihdr[11] = 0; ihdr[12] = 0;
  return Buffer.concat([Buffer.from([137, 80, 78, 71, 13, 10, 26, 10]), chunk("IHDR", ihdr), chunk("IDAT", deflateSync(raw)), chunk("IEND", Buffer.alloc(0))]);
}

let got = 0, failed = null, child = null;
const finish = (code) => {
  if (child && child.exitCode === null) {
    try { process.kill(child.pid, "SIGKILL"); } catch { /* already gone */ }
  }
  server.close();
  rmSync(profile, { recursive: true, force: true });
  process.exit(code);
};
const body = (req) => new Promise((res) => { const parts = []; req.on("data", (d) => parts.push(d)); req.on("end", () => res(Buffer.concat(parts))); });
const server = createServer(async (req, res) => {
  const url = new URL(req.url, "http://127.0.0.1");
  try {
    if (req.method === "POST") {
      const data = await body(req);
      res.end("ok");
      if (url.pathname === "/log") console.log(`three.js: ${data}`);
      else if (url.pathname === "/error") { failed = data.toString(); console.log(`FAIL three.js in the browser: ${failed}`); finish(1); }
      else if (url.pathname.startsWith("/result/")) {
        const k = Number(url.pathname.split("/")[2]);
        const w = Number(url.searchParams.get("w")), h = Number(url.searchParams.get("h"));
        let f = new Float32Array(data.buffer, data.byteOffset, data.byteLength / 4);
        if (url.searchParams.get("origin") === "bottom") {
          const flipped = new Float32Array(f.length);
          for (let y = 0; y < h; y++) flipped.set(f.subarray((h - 1 - y) * w * 4, (h - y) * w * 4), y * w * 4);
          f = flipped;
        }
        writeFileSync(join(outDir, `${k}.png`), png16(f, w, h));
        console.log(`ok   ${jobs[k].glb}: ${w}×${h} -> ${join(outDir, `${k}.png`)}`);
        got++;
      } else if (url.pathname === "/done") {
        let ok = got === jobs.length;
        if (ok && gtex) {
          for (let k = 0; k < jobs.length; k++) {
            const [match, stock] = compareWithGtex(k);
            const pass = match >= minPsnr;
            ok &&= pass;
            console.log(`${pass ? "ok  " : "FAIL"} ${jobs[k].glb} (${jobs[k].cameraFile}): gtex render --match three ${match.toFixed(2)} dB ` +
              `(at least ${minPsnr}), stock gtex render ${stock.toFixed(2)} dB`);
          }
        }
        finish(ok ? 0 : 1);
      }
      return;
    }
    let file;
    if (url.pathname === "/" || url.pathname === "/index.html") { res.setHeader("content-type", "text/html"); res.end(page); return; }
    if (url.pathname === "/jobs.json") { res.setHeader("content-type", "application/json"); res.end(JSON.stringify(jobs.map((j) => ({ camera: j.camera })))); return; }
    if (url.pathname.startsWith("/glb/")) file = jobs[Number(url.pathname.slice(5).split(".")[0])].glb;
    else if (url.pathname.startsWith("/three/")) {
      file = normalize(join(threeRoot, url.pathname.slice("/three/".length)));
      if (!file.startsWith(threeRoot)) throw new Error("outside three");
    } else { res.statusCode = 404; res.end(); return; }
    res.setHeader("content-type", types[extname(file)] || "application/octet-stream");
    res.end(readFileSync(file));
  } catch (e) {
    res.statusCode = 404;
    res.end(String(e));
  }
});
const profile = mkdtempSync(join(tmpdir(), "gtex-chromium-"));
server.listen(0, "127.0.0.1", () => {
  const port = server.address().port;
  const flags = [
    "--no-sandbox", "--no-first-run", "--no-default-browser-check", `--user-data-dir=${profile}`,
    "--enable-unsafe-webgpu", "--enable-features=Vulkan", "--use-vulkan=swiftshader", "--use-webgpu-adapter=swiftshader",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--remote-debugging-port=0",
    `http://127.0.0.1:${port}/`,
  ];
  child = spawn(browser, flags, { stdio: ["ignore", "ignore", "pipe"] });
  let err = "";
  child.stderr.on("data", (d) => { err = (err + d).slice(-4000); });
  child.on("error", (e) => { console.log(`FAIL starting ${browser}: ${e.message}`); finish(1); });
  child.on("exit", (code) => { if (got < jobs.length && failed === null) { console.log(`FAIL ${browser} exited (${code}) before the renders: ${err.trim().split("\n").slice(-3).join(" | ")}`); finish(1); } });
});
setTimeout(() => { console.log(`FAIL timed out with ${got} of ${jobs.length} renders`); finish(1); }, Number(process.env.GTEX_BROWSER_TIMEOUT_S || 300) * 1000);
