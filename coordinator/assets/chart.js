// A small line chart on <canvas>: one line per series, nice axis ticks, the latest values in the title and the
// values under the pointer. Sized by CSS; redrawn on resize and when its series change.
'use strict';

/** About `count` round tick values covering [lo, hi]. */
function niceTicks(lo, hi, count) {
  const span = hi - lo;
  if (!(span > 0)) return [lo];
  const raw = span / Math.max(1, count);
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const norm = raw / mag;
  const step = (norm >= 5 ? 10 : norm >= 2 ? 5 : norm >= 1 ? 2 : 1) * mag;
  const ticks = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) {
    ticks.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  }
  return ticks;
}

class LineChart {
  /**
   * @param {HTMLElement} parent where the chart goes
   * @param {{title: string, key?: string, format?: (v:number)=>string}} opts
   */
  constructor(parent, opts) {
    this.opts = opts;
    this.format = opts.format || ((v) => MDD.num(v, 4));
    this.series = [];
    this.hover = null;
    this.lastEl = MDD.el('span', { class: 'last' });
    this.canvas = MDD.el('canvas', { 'data-chart': opts.key || opts.title, role: 'img', 'aria-label': opts.title });
    this.root = MDD.el('div', { class: 'chart' },
      MDD.el('div', { class: 'title' }, MDD.el('span', {}, opts.title), this.lastEl), this.canvas);
    parent.append(this.root);
    this.pending = false;
    if (window.ResizeObserver) new ResizeObserver(() => this.redraw()).observe(this.canvas);
    this.canvas.addEventListener('mousemove', (e) => {
      const r = this.canvas.getBoundingClientRect();
      this.hover = e.clientX - r.left;
      this.redraw();
    });
    this.canvas.addEventListener('mouseleave', () => { this.hover = null; this.redraw(); });
  }

  /** @param {{name: string, color: string, points: number[][]}[]} series points are [x, y], x ascending */
  setSeries(series) {
    this.series = series;
    this.redraw();
  }

  /** Draw soon (coalescing bursts of updates). */
  redraw() {
    if (this.pending) return;
    this.pending = true;
    setTimeout(() => { this.pending = false; this.draw(); }, 30);
  }

  draw() {
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth, h = c.clientHeight;
    if (w === 0 || h === 0) return;
    c.width = Math.round(w * dpr);
    c.height = Math.round(h * dpr);
    const g = c.getContext('2d');
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.fillStyle = '#ffffff';
    g.fillRect(0, 0, w, h);
    g.font = '11px system-ui, "DejaVu Sans", sans-serif';

    const finite = (p) => Number.isFinite(p[0]) && Number.isFinite(p[1]);
    const all = this.series.flatMap((s) => s.points.filter(finite));
    this.lastEl.textContent = this.series
      .filter((s) => s.points.length > 0)
      .map((s) => `${s.name} ${this.format(s.points[s.points.length - 1][1])}`)
      .join(' · ');
    if (all.length === 0) {
      g.fillStyle = '#94a3b8';
      g.textAlign = 'center';
      g.fillText('waiting for data', w / 2, h / 2);
      return;
    }
    let x0 = Math.min(...all.map((p) => p[0])), x1 = Math.max(...all.map((p) => p[0]));
    let y0 = Math.min(...all.map((p) => p[1])), y1 = Math.max(...all.map((p) => p[1]));
    if (x0 === x1) { x0 -= 1; x1 += 1; }
    if (y0 === y1) { const d = Math.abs(y0) * 0.1 || 1; y0 -= d; y1 += d; }
    const pad = (y1 - y0) * 0.06;
    y0 -= pad; y1 += pad;

    const yTicks = niceTicks(y0, y1, h < 160 ? 3 : 4);
    const labels = yTicks.map((v) => MDD.num(v, 3));
    const left = Math.max(...labels.map((l) => g.measureText(l).width)) + 10;
    const m = { l: left, r: 8, t: 6, b: 18 };
    const X = (x) => m.l + ((x - x0) / (x1 - x0)) * (w - m.l - m.r);
    const Y = (y) => h - m.b - ((y - y0) / (y1 - y0)) * (h - m.t - m.b);

    g.strokeStyle = '#eef0f3';
    g.lineWidth = 1;
    g.fillStyle = '#6b7280';
    g.textAlign = 'right';
    g.textBaseline = 'middle';
    yTicks.forEach((v, i) => {
      const y = Math.round(Y(v)) + 0.5;
      g.beginPath(); g.moveTo(m.l, y); g.lineTo(w - m.r, y); g.stroke();
      g.fillText(labels[i], m.l - 5, y);
    });
    const xTicks = niceTicks(x0, x1, Math.max(2, Math.floor((w - m.l) / 70))).filter((v) => Number.isInteger(v) || x1 - x0 < 5);
    g.textAlign = 'center';
    g.textBaseline = 'top';
    for (const v of xTicks) {
      const x = Math.round(X(v)) + 0.5;
      g.beginPath(); g.moveTo(x, m.t); g.lineTo(x, h - m.b); g.stroke();
      g.fillText(MDD.num(v, 6), x, h - m.b + 4);
    }
    g.strokeStyle = '#cbd5e1';
    g.beginPath(); g.moveTo(m.l + 0.5, m.t); g.lineTo(m.l + 0.5, h - m.b + 0.5); g.lineTo(w - m.r, h - m.b + 0.5); g.stroke();

    for (const s of this.series) {
      const pts = s.points.filter(finite);
      if (pts.length === 0) continue;
      g.strokeStyle = s.color;
      g.fillStyle = s.color;
      g.lineWidth = 1.8;
      g.lineJoin = 'round';
      g.beginPath();
      pts.forEach((p, i) => (i === 0 ? g.moveTo(X(p[0]), Y(p[1])) : g.lineTo(X(p[0]), Y(p[1]))));
      g.stroke();
      if (pts.length <= 40) {
        for (const p of pts) { g.beginPath(); g.arc(X(p[0]), Y(p[1]), 2.4, 0, 2 * Math.PI); g.fill(); }
      }
    }

    if (this.hover !== null) {
      const xv = x0 + ((this.hover - m.l) / (w - m.l - m.r)) * (x1 - x0);
      g.strokeStyle = '#94a3b8';
      g.beginPath(); g.moveTo(this.hover + 0.5, m.t); g.lineTo(this.hover + 0.5, h - m.b); g.stroke();
      const parts = [];
      for (const s of this.series) {
        const pts = s.points.filter(finite);
        if (pts.length === 0) continue;
        let best = pts[0];
        for (const p of pts) if (Math.abs(p[0] - xv) < Math.abs(best[0] - xv)) best = p;
        parts.push(`${s.name}@${best[0]} ${this.format(best[1])}`);
      }
      g.textAlign = 'left';
      g.textBaseline = 'top';
      g.fillStyle = '#111827';
      g.fillText(parts.join('  '), m.l + 4, m.t + 2);
    }
  }
}
