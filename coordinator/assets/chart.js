// A small line chart on <canvas>: one line per series, nice axis ticks, the latest values in the title and the
// values under the pointer. Sized by CSS; redrawn on resize and when its series change.
'use strict';

/** Round tick values covering [lo, hi], about `count` of them and at least 3 where the spacing allows, at least
 * `minStep` apart: {ticks, step}. Spacings follow 1, 2, 5 × 10^k. */
function niceTicks(lo, hi, count, minStep = 0) {
  const span = hi - lo;
  if (!(span > 0)) return { ticks: [lo], step: 1 };
  const raw = span / Math.max(1, count);
  let mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const norm = raw / mag;
  // The smallest of 1, 2, 5, 10 × mag that is at least the raw spacing; k indexes [1, 2, 5].
  let k = norm <= 1 ? 0 : norm <= 2 ? 1 : norm <= 5 ? 2 : 0;
  if (norm > 5) mag *= 10;
  const ticksAt = (step) => {
    const ticks = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) {
      ticks.push(Math.abs(v) < step * 1e-9 ? 0 : v);
    }
    return ticks;
  };
  let step = Math.max(minStep, [1, 2, 5][k] * mag);
  let ticks = ticksAt(step);
  while (ticks.length < 3 && step > minStep) {
    if (k === 0) { k = 2; mag /= 10; } else { k -= 1; }
    const smaller = [1, 2, 5][k] * mag;
    if (smaller < minStep) break;
    step = smaller;
    ticks = ticksAt(step);
  }
  return { ticks, step };
}

/** A tick label with as many decimals as the tick spacing needs. */
function tickLabel(v, step) {
  const a = Math.abs(v);
  if (step < 1e-3 || a >= 1e5) return a === 0 ? '0' : v.toExponential(2);
  const decimals = Math.max(0, Math.min(6, -Math.floor(Math.log10(step) + 1e-9)));
  return v.toFixed(decimals);
}

/** [min, max] of coordinate `i` of the points (a loop: spreading long series overflows the stack). */
function extent(points, i) {
  let lo = Infinity, hi = -Infinity;
  for (const p of points) { if (p[i] < lo) lo = p[i]; if (p[i] > hi) hi = p[i]; }
  return [lo, hi];
}

/** The y range of some points, padded, never empty. */
function yRange(points) {
  let [y0, y1] = extent(points, 1);
  if (y0 === y1) { const d = Math.abs(y0) * 0.1 || 1; y0 -= d; y1 += d; }
  const pad = (y1 - y0) * 0.06;
  return [y0 - pad, y1 + pad];
}

class LineChart {
  /**
   * @param {HTMLElement} parent where the chart goes
   * @param {{title: string, key?: string, format?: (v:number)=>string, dualAxis?: boolean}} opts
   *   dualAxis: two series get a y axis each (left and right, in their colours): for quantities of different
   *   units, such as the two branches' total losses.
   */
  constructor(parent, opts) {
    this.opts = opts;
    this.format = opts.format || ((v) => MDD.num(v, 4));
    this.series = [];
    this.hover = null;
    this.lastEl = MDD.el('span', { class: 'last' });
    this.canvas = MDD.el('canvas', { 'data-chart': opts.key || opts.title, role: 'img', 'aria-label': opts.title });
    this.root = MDD.el('div', { class: 'chart' },
      MDD.el('div', { class: 'title', title: opts.title }, opts.title), this.lastEl, this.canvas);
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
    let [x0, x1] = extent(all, 0);
    if (x0 === x1) x1 = x0 + 1;
    const visible = this.series.map((s) => ({ ...s, points: s.points.filter(finite) })).filter((s) => s.points.length > 0);
    // One y scale per group: both series share one unless the chart has an axis per series.
    const groups = this.opts.dualAxis && visible.length === 2 ? visible.map((s) => [s]) : [visible];
    const scales = groups.map((grp) => {
      const [y0, y1] = yRange(grp.flatMap((s) => s.points));
      const t = niceTicks(y0, y1, h < 160 ? 3 : 4);
      return { y0, y1, ticks: t.ticks, labels: t.ticks.map((v) => tickLabel(v, t.step)), color: groups.length > 1 ? grp[0].color : '#6b7280' };
    });
    const width = (sc) => Math.max(...sc.labels.map((l) => g.measureText(l).width));
    const m = { l: width(scales[0]) + 10, r: scales.length > 1 ? width(scales[1]) + 10 : 8, t: 6, b: 18 };
    const X = (x) => m.l + ((x - x0) / (x1 - x0)) * (w - m.l - m.r);
    const Y = (sc, y) => h - m.b - ((y - sc.y0) / (sc.y1 - sc.y0)) * (h - m.t - m.b);

    g.lineWidth = 1;
    g.textBaseline = 'middle';
    scales.forEach((sc, k) => {
      g.fillStyle = sc.color;
      g.textAlign = k === 0 ? 'right' : 'left';
      sc.ticks.forEach((v, i) => {
        const y = Math.round(Y(sc, v)) + 0.5;
        if (k === 0) {
          g.strokeStyle = '#eef0f3';
          g.beginPath(); g.moveTo(m.l, y); g.lineTo(w - m.r, y); g.stroke();
        }
        g.fillText(sc.labels[i], k === 0 ? m.l - 5 : w - m.r + 5, y);
      });
    });
    const xt = niceTicks(x0, x1, Math.max(2, Math.floor((w - m.l - m.r) / 70)), this.opts.integerX === false ? 0 : 1);
    g.fillStyle = '#6b7280';
    g.textAlign = 'center';
    g.textBaseline = 'top';
    g.strokeStyle = '#eef0f3';
    for (const v of xt.ticks) {
      const x = Math.round(X(v)) + 0.5;
      g.beginPath(); g.moveTo(x, m.t); g.lineTo(x, h - m.b); g.stroke();
      g.fillText(tickLabel(v, xt.step), x, h - m.b + 4);
    }
    g.strokeStyle = '#cbd5e1';
    g.beginPath(); g.moveTo(m.l + 0.5, m.t); g.lineTo(m.l + 0.5, h - m.b + 0.5); g.lineTo(w - m.r, h - m.b + 0.5); g.stroke();

    groups.forEach((grp, k) => {
      for (const s of grp) {
        const pts = s.points;
        g.strokeStyle = s.color;
        g.fillStyle = s.color;
        g.lineWidth = 1.8;
        g.lineJoin = 'round';
        g.beginPath();
        pts.forEach((p, i) => (i === 0 ? g.moveTo(X(p[0]), Y(scales[k], p[1])) : g.lineTo(X(p[0]), Y(scales[k], p[1]))));
        g.stroke();
        if (pts.length <= 40) {
          for (const p of pts) { g.beginPath(); g.arc(X(p[0]), Y(scales[k], p[1]), 2.4, 0, 2 * Math.PI); g.fill(); }
        }
      }
    });

    if (this.hover !== null) {
      const xv = x0 + ((this.hover - m.l) / (w - m.l - m.r)) * (x1 - x0);
      g.strokeStyle = '#94a3b8';
      g.beginPath(); g.moveTo(this.hover + 0.5, m.t); g.lineTo(this.hover + 0.5, h - m.b); g.stroke();
      const parts = [];
      for (const s of visible) {
        let best = s.points[0];
        for (const p of s.points) if (Math.abs(p[0] - xv) < Math.abs(best[0] - xv)) best = p;
        parts.push(`${s.name}@${best[0]} ${this.format(best[1])}`);
      }
      g.textAlign = 'left';
      g.textBaseline = 'top';
      g.fillStyle = '#111827';
      g.fillText(parts.join('  '), m.l + 4, m.t + 2);
    }
  }
}
