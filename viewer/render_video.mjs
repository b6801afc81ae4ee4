// Render a `loco-eval view` page to a video, headless: Chromium (Debian's, driven by
// playwright-core) seeks the replay frame by frame, each screenshot goes to ffmpeg.
//   node viewer/render_video.mjs PAGE.html OUT.mp4 [--fps 25] [--speed 1] [--from S] [--to S]
//     [--width 960] [--height 640] [--camera follow|fixed]
// OUT ending in .gif writes a GIF (palette pass) instead of H.264 MP4.
import { spawn } from "node:child_process";
import { launchChromium, pageUrl } from "./browser.mjs";

const args = process.argv.slice(2);
const opt = (name, dflt) => {
  const i = args.indexOf(`--${name}`);
  return i >= 0 ? args[i + 1] : dflt;
};
const [page_path, out] = args.filter((a, i) => !a.startsWith("--") && !(i > 0 && args[i - 1].startsWith("--")));
if (!page_path || !out) {
  console.error("usage: node viewer/render_video.mjs PAGE.html OUT.mp4|OUT.gif [--fps 25] [--speed 1] [--from S] [--to S] [--width 960] [--height 640] [--camera follow|fixed]");
  process.exit(2);
}
const fps = parseFloat(opt("fps", "25")), speed = parseFloat(opt("speed", "1"));
const width = parseInt(opt("width", "960")), height = parseInt(opt("height", "640"));
const gif = out.toLowerCase().endsWith(".gif");
const encode = gif
  ? ["-vf", "split[a][b];[a]palettegen=max_colors=128[p];[b][p]paletteuse=dither=bayer", "-loop", "0"]
  : ["-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "23", "-preset", "veryfast", "-movflags", "+faststart"];
const ffmpeg = spawn("ffmpeg", ["-y", "-loglevel", "error", "-f", "image2pipe", "-framerate", String(fps), "-c:v", "png", "-i", "-", ...encode, out],
  { stdio: ["pipe", "inherit", "inherit"] });
const ffmpegDone = new Promise((ok, fail) => ffmpeg.on("close", (c) => (c === 0 ? ok() : fail(new Error(`ffmpeg exited with ${c}`)))));

const browser = await launchChromium();
let frames = 0;
try {
  const page = await browser.newPage({ viewport: { width, height } });
  const errors = [];
  page.on("pageerror", (e) => errors.push(String(e)));
  await page.goto(pageUrl(page_path, `#paused&camera=${opt("camera", "follow")}`));
  await page.waitForFunction(() => window.loco !== undefined, null, { timeout: 60000 });
  if (errors.length) throw new Error(`the page failed: ${errors.join("; ")}`);
  const [t0, t1] = await page.evaluate(() => [window.loco.T0, window.loco.T_END]);
  const from = parseFloat(opt("from", String(t0))), to = Math.min(t1, parseFloat(opt("to", String(t1))));
  for (let t = from; t <= to + 1e-9; t += speed / fps) {
    await page.evaluate((time) => window.loco.seek(time), t);
    const png = await page.screenshot({ type: "png" });
    if (!ffmpeg.stdin.write(png)) await new Promise((r) => ffmpeg.stdin.once("drain", r));
    frames++;
  }
} finally {
  ffmpeg.stdin.end();
  await browser.close();
}
await ffmpegDone;
console.log(JSON.stringify({ video: out, frames, fps }));
