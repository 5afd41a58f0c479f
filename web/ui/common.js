// What the three pages share: the server's WebSocket address, words on screen, drawing rendered
// frames in order, and a small line chart.

import { PixelFormat } from '../lib/protocol.js';

/** `ws://` or `wss://` to this page's own server. */
export function socketUrl() {
  const scheme = location.protocol === 'https:' ? 'wss:' : 'ws:';
  return `${scheme}//${location.host}/ws`;
}

/** Sets an element's text, and shows it (or hides it when `text` is empty). */
export function say(element, text) {
  element.textContent = text;
  element.hidden = !text;
}

/**
 * Draws rendered frames on a canvas in the order they came, skipping any that a newer one
 * overtook while it decoded. JPEG goes through `ImageDecoder` where the browser has it, else
 * `createImageBitmap`; RGBA8 is put as it is.
 */
export class FramePainter {
  constructor(canvas) {
    this.canvas = canvas;
    this.context = canvas.getContext('2d');
    this.newest = -1n;
    this.drawn = 0;
    this.decoder = typeof globalThis.ImageDecoder === 'function' ? 'ImageDecoder' : 'createImageBitmap';
  }

  /** A new client numbers its frames from 1 again. */
  restart() {
    this.newest = -1n;
  }

  async paint(frame) {
    if (frame.sequence <= this.newest) return false;
    this.newest = frame.sequence;
    let image;
    let release = () => {};
    if (frame.format === PixelFormat.RGBA8) {
      image = null;
    } else if (this.decoder === 'ImageDecoder') {
      const decoder = new ImageDecoder({ data: frame.payload, type: 'image/jpeg' });
      try {
        image = (await decoder.decode()).image;
      } catch (err) {
        decoder.close();
        throw err;
      }
      release = () => {
        image.close();
        decoder.close();
      };
    } else {
      image = await createImageBitmap(new Blob([frame.payload], { type: 'image/jpeg' }));
      release = () => image.close();
    }
    try {
      if (frame.sequence !== this.newest) return false;
      if (this.canvas.width !== frame.width || this.canvas.height !== frame.height) {
        this.canvas.width = frame.width;
        this.canvas.height = frame.height;
      }
      if (image === null) {
        const pixels = new ImageData(new Uint8ClampedArray(frame.payload), frame.width, frame.height);
        this.context.putImageData(pixels, 0, 0);
      } else {
        this.context.drawImage(image, 0, 0, frame.width, frame.height);
      }
      this.drawn += 1;
      return true;
    } finally {
      release();
    }
  }
}

/** A line chart of several series over the last `spanS` seconds, drawn on a canvas. */
export class Chart {
  constructor(canvas, { unit, spanS = 60 }) {
    this.canvas = canvas;
    this.unit = unit;
    this.spanS = spanS;
    this.series = new Map();
  }

  add(name, colour, t, value) {
    if (!Number.isFinite(value)) return;
    let s = this.series.get(name);
    if (!s) {
      s = { colour, points: [] };
      this.series.set(name, s);
    }
    s.colour = colour;
    s.points.push([t, value]);
    while (s.points.length && s.points[0][0] < t - this.spanS) s.points.shift();
  }

  /** Forgets the series not in `names`. */
  keep(names) {
    for (const name of [...this.series.keys()]) if (!names.has(name)) this.series.delete(name);
  }

  draw(now) {
    const { canvas } = this;
    const g = canvas.getContext('2d');
    const w = canvas.width;
    const h = canvas.height;
    g.clearRect(0, 0, w, h);
    let top = 1;
    for (const s of this.series.values()) for (const [, v] of s.points) top = Math.max(top, v);
    top *= 1.15;
    g.strokeStyle = '#445';
    g.fillStyle = '#99a';
    g.font = '11px sans-serif';
    g.lineWidth = 1;
    for (const f of [0, 0.5, 1]) {
      const y = h - 14 - f * (h - 24);
      g.beginPath();
      g.moveTo(36, y);
      g.lineTo(w, y);
      g.stroke();
      g.fillText(`${(top * f).toFixed(top < 10 ? 1 : 0)}`, 2, y + 4);
    }
    g.fillText(`${this.unit}, last ${this.spanS} s`, 40, h - 2);
    for (const [name, s] of this.series) {
      g.strokeStyle = s.colour;
      g.lineWidth = 2;
      g.beginPath();
      s.points.forEach(([t, v], i) => {
        const x = 36 + ((t - (now - this.spanS)) / this.spanS) * (w - 36);
        const y = h - 14 - (v / top) * (h - 24);
        if (i === 0) g.moveTo(x, y);
        else g.lineTo(x, y);
      });
      g.stroke();
      const last = s.points[s.points.length - 1];
      if (last) {
        g.fillStyle = s.colour;
        g.fillText(name, w - 90, 12 + 12 * [...this.series.keys()].indexOf(name));
      }
    }
  }
}
