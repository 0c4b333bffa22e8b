// The job page: loss curves of both branches, learning rate and timing, validation curves and table, the
// latest sample row and the gallery over training, kept live by the job's server-sent events.
'use strict';

(() => {
  const { el, num } = MDD;
  const jobId = decodeURIComponent(location.pathname.split('/').filter(Boolean).pop() || '');
  const base = `/api/jobs/${encodeURIComponent(jobId)}`;

  const TERM_LABELS = {
    'total': 'total loss',
    'L_S,u': 'L_S,u — sup likelihood + filtering',
    "L_S,u'": "L_S,u' — sup likelihood",
    'filter': 'unprojected point filtering',
    'L_S,d': 'L_S,d — distillation into sup',
    'L_U,u': 'L_U,u — σ-weighted photometric',
    'L_U,d': 'L_U,d — distillation into unsup',
    'L_smooth': 'L_smooth — edge-aware smoothness',
    'L_S': 'L_S — combined, LiDAR part',
    'L_U': 'L_U — combined, photometric part',
    'abs_err': '|D − D_GT| on LiDAR pixels (m)',
    'pe': 'min reprojection error',
    'distill_ess': 'distillation weights: effective sample size / pixels',
    'distill_nosignal': 'share of distillation weight where the teacher had no depth signal',
  };
  const TERM_ORDER = Object.keys(TERM_LABELS);
  const IMAGE_SLOTS = [
    ['input', 'input'],
    ['sup_depth', 'sup depth'],
    ['sup_sigma', 'sup uncertainty σ'],
    ['unsup_depth', 'unsup depth'],
    ['unsup_sigma', 'unsup uncertainty σ'],
  ];

  const state = {
    summary: null,
    detail: null,
    metrics: new Map(), // "branch:step" → point
    evals: new Map(), // "branch:split:step" → evaluation
    samples: null,
  };
  // Read by the browser test and handy in the console.
  const probe = { metricPoints: 0, pointsByBranch: {}, evalPoints: 0, liveMetricEvents: 0, samplesStep: null, loaded: false };
  window.mddDashboard = probe;

  const charts = { loss: new Map(), timing: new Map(), val: new Map() };

  function chartIn(group, container, key, title, extra) {
    let c = charts[group].get(key);
    if (!c) {
      c = new LineChart(document.getElementById(container), { title, key: `${group}:${key}`, ...extra });
      charts[group].set(key, c);
    }
    return c;
  }

  function byBranch() {
    const out = { sup: [], unsup: [] };
    for (const m of state.metrics.values()) (out[m.branch] || (out[m.branch] = [])).push(m);
    for (const b of Object.keys(out)) out[b].sort((a, c) => a.step - c.step);
    return out;
  }

  function seriesOf(points, get) {
    return MDD.BRANCHES.filter((b) => points[b] && points[b].some((m) => get(m) !== undefined))
      .map((b) => ({
        name: b,
        color: MDD.BRANCH_COLOR[b],
        points: points[b].filter((m) => get(m) !== undefined).map((m) => [m.step, get(m)]),
      }));
  }

  let chartTimer = null;
  function scheduleCharts() {
    if (chartTimer) return;
    chartTimer = setTimeout(() => { chartTimer = null; renderCharts(); }, 150);
  }

  function renderCharts() {
    const pts = byBranch();
    const terms = new Set();
    for (const m of state.metrics.values()) Object.keys(m.losses).forEach((t) => terms.add(t));
    const ordered = [...TERM_ORDER.filter((t) => terms.has(t)), ...[...terms].filter((t) => !TERM_LABELS[t]).sort()];
    // Terms that appear later (a resumed run, a new diagnostic) go in their place: rebuild when the set grows.
    if (ordered.some((t) => !charts.loss.has(t))) {
      document.getElementById('loss-charts').replaceChildren();
      charts.loss.clear();
    }
    for (const t of ordered) {
      // The branches' losses are different quantities: an axis each where both have the term.
      chartIn('loss', 'loss-charts', t, TERM_LABELS[t] || t, { dualAxis: true }).setSeries(seriesOf(pts, (m) => m.losses[t]));
    }
    chartIn('timing', 'timing-charts', 'lr', 'learning rate').setSeries(seriesOf(pts, (m) => m.lr));
    chartIn('timing', 'timing-charts', 'step', 'step time (s)').setSeries(seriesOf(pts, (m) => m.step_ms / 1000));
    chartIn('timing', 'timing-charts', 'exchange', 'exchange wait (s)').setSeries(seriesOf(pts, (m) => m.exchange_ms / 1000));
    chartIn('timing', 'timing-charts', 'data', 'data wait (s)').setSeries(seriesOf(pts, (m) => (m.data_wait_ms || 0) / 1000));
    probe.metricPoints = state.metrics.size;
    probe.pointsByBranch = Object.fromEntries(Object.entries(pts).map(([b, v]) => [b, v.length]));
    document.body.dataset.metricPoints = String(state.metrics.size);
    const n = MDD.BRANCHES.map((b) => `${b} ${(pts[b] || []).length}`).join(', ');
    document.getElementById('points').textContent = `points: ${n}`;
    MDD.fill(document.getElementById('legend'), MDD.BRANCHES.filter((b) => (pts[b] || []).length > 0).map((b) =>
      el('span', {}, el('span', { class: 'sw', style: `background:${MDD.BRANCH_COLOR[b]}` }), b)));
  }

  function renderVal() {
    const evals = [...state.evals.values()];
    const val = evals.filter((e) => e.split === 'val');
    // The columns ([name, lower is better]) come with the job's detail; an evaluation that arrives before it is
    // drawn when the detail loads.
    const columns = (state.detail ? state.detail.metric_columns : []).filter(([k]) => evals.some((e) => e.metrics[k] !== undefined));
    const metrics = columns.map(([k]) => k);
    const pts = { sup: [], unsup: [] };
    for (const e of val.sort((a, b) => a.step - b.step)) (pts[e.branch] || (pts[e.branch] = [])).push(e);
    for (const [k, lower] of columns) {
      chartIn('val', 'val-charts', k, `${k} ${lower ? '↓' : '↑'}`).setSeries(seriesOf(pts, (e) => e.metrics[k]));
    }
    const table = document.getElementById('val-table');
    const head = el('tr', {}, el('th', {}, 'split'), el('th', { class: 'num' }, 'step'), el('th', {}, 'branch'),
      el('th', { class: 'num' }, 'images'), metrics.map((k) => el('th', { class: 'num' }, k)));
    const sorted = evals.sort((a, b) => (a.split === b.split ? 0 : a.split === 'val' ? -1 : 1) || a.step - b.step || a.branch.localeCompare(b.branch));
    const rows = sorted.map((e) => el('tr', { class: e.split === 'test' ? 'test' : null },
      el('td', {}, e.split), el('td', { class: 'num' }, e.step), el('td', {}, MDD.branch(e.branch)),
      el('td', { class: 'num' }, e.images), metrics.map((k) => el('td', { class: 'num' }, num(e.metrics[k])))));
    MDD.fill(table, el('thead', {}, head), el('tbody', {}, rows));
    if (evals.length === 0) MDD.fill(table, el('tbody', {}, el('tr', {}, el('td', { class: 'empty' }, 'No evaluation yet.'))));
    document.getElementById('val-note').textContent = evals.length ? `${val.length} validation, ${evals.length - val.length} test` : '';
    probe.evalPoints = state.evals.size;
  }

  /** The charts' settings (log scale, smoothing: every chart of the page, kept in the browser) and the CSV
   * downloads of the job's history. */
  function setupControls() {
    const log = document.getElementById('log-y');
    const smooth = document.getElementById('smoothing');
    const shown = document.getElementById('smoothing-value');
    log.checked = ChartSettings.log;
    smooth.value = String(ChartSettings.smoothing);
    shown.textContent = ChartSettings.smoothing.toFixed(2);
    log.addEventListener('change', () => ChartSettings.set({ log: log.checked }));
    smooth.addEventListener('input', () => {
      const v = Number(smooth.value);
      shown.textContent = v.toFixed(2);
      ChartSettings.set({ smoothing: v });
    });
    document.getElementById('csv-metrics').href = `${base}/metrics.csv`;
    document.getElementById('csv-evals').href = `${base}/evals.csv`;
  }

  /** A row's five figures; images keep their element when the URL is unchanged (no flicker). */
  function figures(row, container, captions) {
    const have = new Map((row ? row.images : []).map((i) => [i.kind, i]));
    const old = new Map([...container.querySelectorAll('img[data-kind]')].map((i) => [i.dataset.kind, i]));
    return IMAGE_SLOTS.map(([kind, label]) => {
      const im = have.get(kind);
      let node;
      if (im) {
        node = old.get(kind);
        if (!node || node.getAttribute('src') !== im.url) {
          node = el('img', { src: im.url, width: im.width, height: im.height, alt: `${label}, step ${row.step}`, 'data-kind': kind });
        }
      } else {
        node = el('div', { class: 'missing', title: row ? 'this job does not train this branch' : 'no sample yet' });
      }
      if (!captions) return node;
      const dims = im ? ` · ${im.width}×${im.height}` : '';
      // The input of the nearest step with a thumbnail, when the maps' step sent none (an exchange's step).
      const other = kind === 'input' && im && row.input_step !== null && row.input_step !== row.step ? ` · of step ${row.input_step}` : '';
      return el('figure', { class: kind === 'input' ? 'input' : null }, el('figcaption', {}, label + other + dims), node);
    });
  }

  function renderSamples(view) {
    state.samples = view;
    const latest = view.latest;
    const box = document.getElementById('latest');
    MDD.fill(box, figures(latest, box, true));
    document.getElementById('latest-step').textContent = latest
      ? `step ${latest.step} · sample ${latest.sample_id} · ${MDD.ago(latest.at_ms)}`
      : 'waiting for the first report';
    probe.samplesStep = latest ? latest.step : null;
    const grid = document.getElementById('gallery');
    const header = [el('div', { class: 'head' }, 'step'), IMAGE_SLOTS.map(([, label]) => el('div', { class: 'head' }, label))];
    const rows = view.gallery.map((r) => [el('div', { class: 'step' }, r.step), figures(r, document.createElement('div'), false)]);
    if (rows.length === 0) MDD.fill(grid, el('div', { class: 'empty', style: 'grid-column:1/-1' }, 'No rows yet.'));
    else MDD.fill(grid, header, rows);
  }

  function fact(k, v) {
    return el('div', { class: 'fact' }, el('div', { class: 'k' }, k), el('div', { class: 'v' }, v));
  }

  function renderSummary() {
    const s = state.summary;
    if (!s) return;
    document.title = `${s.name} (${s.id}) · mdd dashboard`;
    MDD.fill(document.getElementById('title'), `${s.name} `, MDD.badge(s.state));
    document.getElementById('subtitle').textContent = `${s.id} · ${s.kind} · created ${new Date(s.created_ms).toLocaleString()}`;
    MDD.fill(document.getElementById('bar'), MDD.progressBar(s.step, s.steps_total));
    const best = s.best_val ? `${num(s.best_val.abs_rel)} (${s.best_val.branch} @${s.best_val.step})` : '—';
    const facts = [
      fact('step', `${s.step} / ${s.steps_total}`),
      fact('ETA', s.eta_s !== null ? MDD.duration(s.eta_s) : '—'),
      fact('speed', s.steps_per_s ? `${num(s.steps_per_s, 3)} steps/s` : '—'),
      fact('exchanges', s.exchanges),
      fact('best val abs_rel', best),
    ];
    for (const b of s.branches) {
      const w = b.worker ? b.worker : 'no worker';
      facts.push(fact(`${b.branch} branch`, `${b.step} step${b.step === 1 ? '' : 's'}${b.finished ? ' ✓' : ''} · ${w}`));
    }
    MDD.fill(document.getElementById('facts'), facts);
    document.getElementById('message').textContent = s.message || '';
  }

  function renderDetail() {
    const d = state.detail;
    if (!d) return;
    document.getElementById('spec').textContent = d.spec_toml;
    const head = el('tr', {}, el('th', { class: 'num' }, 'run'), el('th', { class: 'num' }, 'from step'),
      el('th', {}, 'started'), el('th', {}, 'sup worker'), el('th', {}, 'unsup worker'), el('th', {}, 'why'));
    const rows = d.runs.map((r) => el('tr', {}, el('td', { class: 'num' }, r.generation), el('td', { class: 'num' }, r.start_step),
      el('td', {}, new Date(r.started_ms).toLocaleString()), el('td', {}, r.workers.sup || '—'),
      el('td', {}, r.workers.unsup || '—'), el('td', {}, r.reason)));
    MDD.fill(document.getElementById('runs'), el('thead', {}, head), el('tbody', {}, rows));
    const n = d.checkpoints.length;
    document.getElementById('checkpoints').textContent = n
      ? `${n} checkpoints stored; the newest complete pair is at step ${d.latest_pair_step ?? '—'}.`
      : 'No checkpoint yet.';
  }

  async function loadAll() {
    try {
      const [detail, metrics, evals, samples] = await Promise.all([
        MDD.api(base), MDD.api(`${base}/metrics`), MDD.api(`${base}/evals`), MDD.api(`${base}/samples`),
      ]);
      state.detail = detail;
      state.summary = detail;
      for (const m of metrics) state.metrics.set(`${m.branch}:${m.step}`, m);
      for (const e of evals) state.evals.set(`${e.branch}:${e.split}:${e.step}`, e);
      renderSummary();
      renderDetail();
      renderCharts();
      renderVal();
      renderSamples(samples);
      probe.loaded = true;
    } catch (e) {
      MDD.fill(document.getElementById('title'), el('span', { class: 'error' }, e.message));
    }
  }

  let detailTimer = null;
  function refreshDetailSoon() {
    if (detailTimer) return;
    detailTimer = setTimeout(async () => {
      detailTimer = null;
      try { state.detail = await MDD.api(base); renderDetail(); } catch (_) { /* the next event retries */ }
    }, 500);
  }

  function connect() {
    let dropped = false;
    const es = new EventSource(`${base}/events`);
    es.onopen = () => {
      MDD.setLive(true, 'live');
      if (dropped) { dropped = false; loadAll(); }
    };
    es.onerror = () => { dropped = true; MDD.setLive(false, 'reconnecting…'); };
    es.addEventListener('status', (ev) => {
      state.summary = JSON.parse(ev.data);
      renderSummary();
    });
    es.addEventListener('metric', (ev) => {
      const m = JSON.parse(ev.data);
      state.metrics.set(`${m.branch}:${m.step}`, m);
      probe.liveMetricEvents += 1;
      scheduleCharts();
    });
    es.addEventListener('eval', (ev) => {
      const e = JSON.parse(ev.data);
      state.evals.set(`${e.branch}:${e.split}:${e.step}`, e);
      renderVal();
    });
    es.addEventListener('samples', (ev) => renderSamples(JSON.parse(ev.data)));
    es.addEventListener('checkpoint', refreshDetailSoon);
    es.addEventListener('resync', loadAll);
  }

  setupControls();
  // Listen first, then load: events that arrive meanwhile merge with what the load returns.
  connect();
  loadAll();
  // Relative times ("12s ago") stay current.
  setInterval(() => { if (state.samples) renderSamples(state.samples); }, 5000);
})();
