// Open a `loco-eval view` page in headless Chromium (Debian's, driven by playwright-core)
// from file:// and report what a person would see, as one JSON line on stdout:
//   node viewer/check_view.mjs PAGE.html [SCREENSHOT_DIR]
// console_errors: every console error and page error; distinct_colours: of the 3D canvas
// (a blank canvas has one); red_centroid_start/end: where the robot's red thighs are on
// screen at t = start and t = end, in the fixed overview camera; bands: the policy bands
// the page drew ([start s, end s, index]) with the colour found on the timeline at each
// band's middle and the colour it should have (a specialist's: its terrain's, as the
// ground is drawn).
import { launchChromium, pageUrl } from "./browser.mjs";
import path from "node:path";

const [page_path, shots] = process.argv.slice(2);
if (!page_path) {
  console.error("usage: node viewer/check_view.mjs PAGE.html [SCREENSHOT_DIR]");
  process.exit(2);
}
const browser = await launchChromium();
const errors = [];
try {
  const page = await browser.newPage({ viewport: { width: 1000, height: 700 } });
  page.on("console", (m) => { if (m.type() === "error") errors.push(m.text()); });
  page.on("pageerror", (e) => errors.push(String(e)));
  await page.goto(pageUrl(page_path, "#paused&camera=fixed"));
  await page.waitForFunction(() => window.loco !== undefined, null, { timeout: 60000 });

  const look = () => page.evaluate(() => {
    const gl = document.querySelector("#scene canvas");
    const c = document.createElement("canvas");
    c.width = gl.width; c.height = gl.height;
    const ctx = c.getContext("2d");
    ctx.drawImage(gl, 0, 0);
    const px = ctx.getImageData(0, 0, c.width, c.height).data;
    const colours = new Set();
    let n = 0, sx = 0, sy = 0;
    for (let i = 0; i < px.length; i += 4) {
      const [r, g, b] = [px[i], px[i + 1], px[i + 2]];
      if (i % 40 === 0) colours.add((r >> 3) << 10 | (g >> 3) << 5 | (b >> 3));
      if (r > 90 && r > 2.2 * g && r > 2.2 * b) { // the thighs (URDF thigh_red)
        const k = i / 4;
        n++; sx += k % c.width; sy += Math.floor(k / c.width);
      }
    }
    return { distinct: colours.size, red_pixels: n, centroid: n ? [sx / n, sy / n] : null };
  });
  const t0 = await page.evaluate(() => window.loco.seek(window.loco.T0));
  const start = await look();
  if (shots) await page.screenshot({ path: path.join(shots, "view_start.png") });
  const t1 = await page.evaluate(() => window.loco.seek(window.loco.T_END));
  const end = await look();
  if (shots) await page.screenshot({ path: path.join(shots, "view_end.png") });
  await page.evaluate(() => window.loco.setCamera("follow"));
  await page.evaluate(() => window.loco.seek(0.5 * (window.loco.T0 + window.loco.T_END)));
  const follow = await look();
  if (shots) await page.screenshot({ path: path.join(shots, "view_follow.png") });

  const bands = await page.evaluate(() => {
    const c = document.getElementById("timeline");
    const ctx = c.getContext("2d");
    const L = window.loco;
    const [top, h] = L.layout.policy;
    return L.policyBands.map(([a, b, i]) => {
      const x = Math.round(0.5 * (L.bandX(a) + L.bandX(b)));
      const p = ctx.getImageData(x, top + Math.floor(h / 2), 1, 1).data;
      const hex = "#" + [p[0], p[1], p[2]].map((v) => v.toString(16).padStart(2, "0")).join("");
      return { start: a, end: b, index: i, policy: i >= 0 ? L.data.timeline.policies[i] : null, drawn: hex, expected: i >= 0 ? L.policyColours[i] : "#333333", width_px: L.bandX(b) - L.bandX(a) };
    });
  });
  console.log(JSON.stringify({
    console_errors: errors, t_start: t0, t_end: t1,
    distinct_colours: start.distinct, red_pixels_start: start.red_pixels, red_pixels_end: end.red_pixels,
    red_pixels_follow: follow.red_pixels,
    red_centroid_start: start.centroid, red_centroid_end: end.centroid, bands,
  }));
} finally {
  await browser.close();
}
