// Debian's Chromium, headless, as the viewer scripts drive it (playwright-core), and the
// file:// address of a page. One place for the flags: software WebGL (the test machines
// have no GPU) and no sandbox (CI runs as root).
import { chromium } from "playwright-core";
import { pathToFileURL } from "node:url";
import path from "node:path";

export function launchChromium() {
  return chromium.launch({
    executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
    headless: true,
    args: ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"],
  });
}

export function pageUrl(file, hash) {
  return pathToFileURL(path.resolve(file)).href + hash;
}
