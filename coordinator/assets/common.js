// Helpers shared by the dashboard's pages: JSON fetches, number and time formatting, a small DOM builder.
'use strict';

const MDD = {
  BRANCH_COLOR: { sup: '#2563eb', unsup: '#ea580c' },
  BRANCHES: ['sup', 'unsup'],

  /** GET a JSON endpoint; a failure throws an Error carrying the server's message. */
  async api(path) {
    const r = await fetch(path, { cache: 'no-store' });
    let body = null;
    try { body = await r.json(); } catch (_) { /* not JSON */ }
    if (!r.ok) {
      const msg = body && body.error ? body.error : `${r.status} ${r.statusText}`;
      throw new Error(`${path}: ${msg}`);
    }
    return body;
  },

  /** A number for tables: 4 significant digits, exponent for very small or large values, — for none. */
  num(v, digits = 4) {
    if (v === null || v === undefined || Number.isNaN(v)) return '—';
    if (!Number.isFinite(v)) return v > 0 ? '∞' : '−∞';
    const a = Math.abs(v);
    if (a !== 0 && (a < 1e-3 || a >= 1e5)) return v.toExponential(2);
    return Number(v.toPrecision(digits)).toString();
  },

  /** Seconds as "1h 02m", "3m 05s" or "12s". */
  duration(s) {
    if (s === null || s === undefined || !Number.isFinite(s)) return '—';
    s = Math.max(0, Math.round(s));
    const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), sec = s % 60;
    const pad = (x) => String(x).padStart(2, '0');
    if (h > 0) return `${h}h ${pad(m)}m`;
    if (m > 0) return `${m}m ${pad(sec)}s`;
    return `${sec}s`;
  },

  /** How long ago a moment (ms since the epoch) was. */
  ago(ms, nowMs = Date.now()) {
    if (!ms) return '—';
    return `${MDD.duration((nowMs - ms) / 1000)} ago`;
  },

  /** el('td', {class: 'num'}, 'text', childNode, ...) */
  el(tag, attrs, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (v === null || v === undefined || v === false) continue;
      if (k === 'class') e.className = v;
      else if (k === 'text') e.textContent = v;
      // Through the CSSOM, which a Content-Security-Policy without 'unsafe-inline' styles allows.
      else if (k === 'style') e.style.cssText = v;
      else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
      else e.setAttribute(k, v === true ? '' : v);
    }
    for (const c of children.flat(Infinity)) {
      if (c === null || c === undefined) continue;
      e.append(c instanceof Node ? c : document.createTextNode(String(c)));
    }
    return e;
  },

  badge(state) {
    return MDD.el('span', { class: `badge ${state}` }, state);
  },

  branch(b) {
    return MDD.el('span', { class: `branch-${b}` }, b);
  },

  progressBar(step, total) {
    const pct = total > 0 ? Math.min(100, (100 * step) / total) : 0;
    return MDD.el('div', { class: 'bar', title: `${step} / ${total}` },
      MDD.el('div', { style: `width:${pct.toFixed(1)}%` }));
  },

  /** Replace a container's children. */
  fill(container, ...children) {
    container.replaceChildren(...children.flat(Infinity).filter((c) => c !== null && c !== undefined));
  },

  /** Show that the page is (or is not) receiving live updates. */
  setLive(on, text) {
    const e = document.getElementById('live');
    if (!e) return;
    e.className = `live ${on ? 'on' : 'off'}`;
    e.textContent = text;
  },
};
