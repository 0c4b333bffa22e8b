// The job page's line charts, drawn by the vendored uPlot (assets/vendor/): one line per series, a y axis per
// branch where their quantities differ, the page's log-scale and smoothing settings, drag to zoom and
// double-click to reset; the latest values (or those under the pointer) above each chart.
'use strict';

/** TensorBoard's smoothing: an exponential moving average debiased for its zero start, over the finite values
 * in order (`weight` 0 = the values themselves, towards 1 = smoother); non-finite values stay as they are. */
function emaSmooth(values, weight) {
  const out = new Array(values.length);
  let last = 0;
  let n = 0;
  for (let i = 0; i < values.length; i++) {
    const v = values[i];
    if (v === null || v === undefined || !Number.isFinite(v)) { out[i] = v; continue; }
    last = last * weight + (1 - weight) * v;
    n += 1;
    out[i] = weight > 0 ? last / (1 - Math.pow(weight, n)) : v;
  }
  return out;
}

/** The settings every chart of the page follows, kept in the browser between visits. */
const ChartSettings = {
  log: false,
  smoothing: 0.6,
  listeners: [],
  load() {
    try {
      const s = JSON.parse(localStorage.getItem('mdd.charts') || '{}');
      if (typeof s.log === 'boolean') this.log = s.log;
      if (typeof s.smoothing === 'number' && s.smoothing >= 0 && s.smoothing < 1) this.smoothing = s.smoothing;
    } catch (_) { /* no storage, or not ours: the defaults */ }
  },
  set(changes) {
    Object.assign(this, changes);
    try { localStorage.setItem('mdd.charts', JSON.stringify({ log: this.log, smoothing: this.smoothing })); } catch (_) { /* private mode */ }
    for (const f of this.listeners) f();
  },
};
ChartSettings.load();

/** Every chart by key, for the settings and the browser test. */
const mddCharts = new Map();
window.mddCharts = mddCharts;

/** A tick label: 3 significant digits, an exponent for very small or large values. */
function chartTick(v) {
  if (v === null || v === undefined) return '';
  const a = Math.abs(v);
  if (a === 0) return '0';
  if (a < 1e-3 || a >= 1e5) return v.toExponential(1);
  return String(Number(v.toPrecision(3)));
}

/** Tick spacings for step axes: whole steps only. */
const STEP_INCRS = [];
for (let e = 0; e < 10; e++) for (const m of [1, 2, 5]) STEP_INCRS.push(m * Math.pow(10, e));

const FONT = '11px system-ui, "DejaVu Sans", sans-serif';
const GRID = { stroke: '#eef0f3', width: 1 };

class LineChart {
  /**
   * @param {HTMLElement} parent where the chart goes
   * @param {{title: string, key?: string, format?: (v:number)=>string, dualAxis?: boolean}} opts
   *   dualAxis: two series get a y axis each (left and right, in their colours): for quantities of different
   *   units, such as the two branches' total losses.
   */
  constructor(parent, opts) {
    this.opts = opts;
    this.key = opts.key || opts.title;
    this.format = opts.format || ((v) => MDD.num(v, 4));
    this.series = [];
    this.plot = null;
    this.shape = '';
    this.lastEl = MDD.el('span', { class: 'last' });
    this.box = MDD.el('div', { class: 'plot', 'data-chart-box': this.key });
    this.root = MDD.el('div', { class: 'chart' },
      MDD.el('div', { class: 'title', title: opts.title }, opts.title), this.lastEl, this.box);
    parent.append(this.root);
    this.pending = false;
    mddCharts.set(this.key, this);
    if (window.ResizeObserver) {
      new ResizeObserver(() => this.resize()).observe(this.box);
    }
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

  resize() {
    if (!this.plot) { this.redraw(); return; }
    const w = this.box.clientWidth, h = this.box.clientHeight;
    if (w > 0 && h > 0 && (w !== this.plot.width || h !== this.plot.height)) this.plot.setSize({ width: w, height: h });
  }

  /** The series on one x array (the union of their steps), non-finite values as gaps. */
  aligned() {
    const visible = this.series
      .map((s) => ({ ...s, points: s.points.filter((p) => Number.isFinite(p[0]) && Number.isFinite(p[1])) }))
      .filter((s) => s.points.length > 0);
    const xs = [...new Set(visible.flatMap((s) => s.points.map((p) => p[0])))].sort((a, b) => a - b);
    const at = new Map(xs.map((x, i) => [x, i]));
    const ys = visible.map((s) => {
      const y = new Array(xs.length).fill(null);
      for (const [x, v] of s.points) y[at.get(x)] = v;
      return y;
    });
    return { visible, xs, ys };
  }

  draw() {
    const w = this.box.clientWidth, h = this.box.clientHeight;
    const { visible, xs, ys } = this.aligned();
    this.showLast(visible, null);
    if (visible.length === 0) {
      this.destroy();
      MDD.fill(this.box, MDD.el('div', { class: 'waiting' }, 'waiting for data'));
      return;
    }
    if (w === 0 || h === 0) return;
    const smoothing = ChartSettings.smoothing;
    const groups = this.opts.dualAxis && visible.length === 2 ? [[0], [1]] : [visible.map((_, i) => i)];
    // A log axis where every value is positive; where some are not (a likelihood can be negative), the
    // symmetric log (asinh) keeps them.
    const distr = groups.map((g) => {
      if (!ChartSettings.log) return 1;
      return g.every((i) => ys[i].every((v) => v === null || v > 0)) ? 3 : 4;
    });
    const shape = JSON.stringify([visible.map((s) => [s.name, s.color]), groups.length, distr, smoothing > 0, w > 0]);
    const data = [xs];
    for (const y of ys) {
      data.push(y);
      if (smoothing > 0) data.push(emaSmooth(y, smoothing));
    }
    if (!this.plot || shape !== this.shape) {
      this.create(visible, groups, distr, data, w, h);
      this.shape = shape;
      return;
    }
    // A zoomed chart stays zoomed when points arrive; otherwise it follows the new points.
    const sx = this.plot.scales.x;
    const old = this.plot.data[0];
    const zoomed = old.length > 1 && (sx.min > old[0] || sx.max < old[old.length - 1]);
    if (zoomed) {
      const { min, max } = sx;
      this.plot.setData(data, false);
      this.plot.setScale('x', { min, max });
    } else {
      this.plot.setData(data);
    }
  }

  destroy() {
    if (this.plot) { this.plot.destroy(); this.plot = null; this.shape = ''; }
  }

  create(visible, groups, distr, data, w, h) {
    this.destroy();
    MDD.fill(this.box);
    const smoothing = ChartSettings.smoothing > 0;
    const scaleOf = (i) => (groups.length > 1 && i === 1 ? 'y2' : 'y');
    const series = [{ label: 'step' }];
    for (const [i, s] of visible.entries()) {
      const scale = scaleOf(i);
      // Smoothed: the raw line faint behind the smoothed one, as TensorBoard draws them. Short series get dots
      // on the line drawn in full colour, so that a single point (a first validation) shows.
      const dots = { show: data[0].length <= 40, size: 5, fill: s.color };
      series.push({ label: s.name, scale, stroke: smoothing ? `${s.color}55` : s.color, width: smoothing ? 1 : 1.8, spanGaps: true, points: smoothing ? { show: false } : dots });
      if (smoothing) series.push({ label: `${s.name} (smoothed)`, scale, stroke: s.color, width: 1.8, spanGaps: true, points: dots });
    }
    const yRange = (d) => (u, min, max) => {
      if (min === null || max === null) return [0, 1];
      if (d === 3) return uPlot.rangeLog(min, max, 10, true);
      if (d === 4) return uPlot.rangeAsinh(min, max, 1, true);
      if (min === max) { const p = Math.abs(min) * 0.1 || 1; return [min - p, max + p]; }
      const pad = (max - min) * 0.06;
      return [min - pad, max + pad];
    };
    const scales = { x: { time: false } };
    groups.forEach((_, k) => { scales[k === 0 ? 'y' : 'y2'] = { distr: distr[k], log: 10, asinh: 1, range: yRange(distr[k]) }; });
    const ySize = (u, values) => (values ? Math.max(...values.map((v) => String(v).length), 1) * 6.5 + 14 : 40);
    const axes = [
      { font: FONT, stroke: '#6b7280', grid: GRID, ticks: { show: false }, incrs: STEP_INCRS, space: 60, values: (u, splits) => splits.map((v) => String(v)) },
    ];
    groups.forEach((g, k) => {
      axes.push({
        scale: k === 0 ? 'y' : 'y2',
        side: k === 0 ? 3 : 1,
        font: FONT,
        stroke: groups.length > 1 ? visible[g[0]].color : '#6b7280',
        grid: k === 0 ? GRID : { show: false },
        ticks: { show: false },
        size: ySize,
        values: (u, splits) => splits.map(chartTick),
      });
    });
    const opts = {
      width: w,
      height: h,
      legend: { show: false },
      cursor: { drag: { x: true, y: false, setScale: true }, points: { size: 6 } },
      scales,
      series,
      axes,
      hooks: { setCursor: [(u) => this.showLast(visible, u.cursor.idx)] },
    };
    this.plot = new uPlot(opts, data, this.box);
    this.groups = groups;
    this.distr = distr;
    const canvas = this.plot.ctx.canvas;
    canvas.dataset.chart = this.key;
    canvas.setAttribute('role', 'img');
    canvas.setAttribute('aria-label', this.opts.title);
  }

  /** The latest value of each series, or the values at data index `idx` (under the pointer). */
  showLast(visible, idx) {
    if (idx === null || idx === undefined || !this.plot) {
      this.lastEl.textContent = visible.map((s) => `${s.name} ${this.format(s.points[s.points.length - 1][1])}`).join(' · ');
      return;
    }
    const d = this.plot.data;
    const per = ChartSettings.smoothing > 0 ? 2 : 1;
    const parts = visible.map((s, i) => {
      const raw = d[1 + i * per][idx];
      const smooth = per === 2 ? d[2 + i * per][idx] : null;
      const text = raw === null ? '—' : this.format(raw);
      return `${s.name} ${text}${smooth !== null && smooth !== undefined ? ` (smoothed ${this.format(smooth)})` : ''}`;
    });
    this.lastEl.textContent = `step ${d[0][idx]}: ${parts.join(' · ')}`;
  }

  /** What the chart shows now, for the browser test: scales, settings and the drawn values. */
  state() {
    const u = this.plot;
    if (!u) return { drawn: false };
    return {
      drawn: true,
      log: ChartSettings.log,
      distr: this.distr,
      smoothing: ChartSettings.smoothing,
      series: u.series.slice(1).map((s) => s.label),
      x: [u.scales.x.min, u.scales.x.max],
      steps: [u.data[0][0], u.data[0][u.data[0].length - 1]],
      y: [u.scales.y.min, u.scales.y.max],
      data: u.data.slice(1),
    };
  }
}

/** Redraw every chart when the page's settings change. */
ChartSettings.listeners.push(() => { for (const c of mddCharts.values()) c.redraw(); });
