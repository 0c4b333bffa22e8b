// The comparison page: one row of final metrics per job (an ablation), the best value of each column marked;
// refreshed every five seconds while jobs are still training.
'use strict';

(() => {
  const { el, num } = MDD;
  const params = new URLSearchParams(location.search);
  const jobs = params.get('jobs') || '';
  const sweep = params.get('sweep') || '';
  const select = document.getElementById('branch');
  select.value = params.get('branch') || 'final';
  select.addEventListener('change', () => {
    params.set('branch', select.value);
    history.replaceState(null, '', `?${params}`);
    load();
  });
  document.getElementById('what').textContent = jobs ? jobs.split(',').join(', ') : sweep ? `jobs of sweep ${sweep}` : 'every job';

  function renderSweeps(c) {
    const links = c.sweeps.map((s) => el('a', { href: `/compare?sweep=${encodeURIComponent(s)}`, class: s === sweep ? 'current' : '' }, s));
    MDD.fill(document.getElementById('sweeps'), links.length ? [el('span', { class: 'muted' }, 'sweeps: '), links] : []);
  }

  function renderSummary(c) {
    const panel = document.getElementById('sweep-panel');
    if (!c.summary) { panel.hidden = true; return; }
    panel.hidden = false;
    document.getElementById('sweep-name').textContent = sweep;
    const cols = c.columns.filter(([k]) => k !== 'aurg');
    const t = document.getElementById('summary');
    const head = el('tr', {}, el('th', {}, 'row'), el('th', {}, 'branch'), el('th', { class: 'num' }, 'seeds'),
      cols.map(([k, lower]) => el('th', { class: 'num' }, `${k} ${lower ? '↓' : '↑'}`)));
    const rows = c.summary.map((l) => el('tr', {},
      el('td', { 'data-label': 'row' }, l.row),
      el('td', { 'data-label': 'branch' }, MDD.branch(l.branch)),
      el('td', { class: 'num', 'data-label': 'seeds' }, String(l.seeds.length)),
      cols.map(([k, lower]) => {
        const s = l.stats[k];
        const best = l.best.includes(k);
        return el('td', { class: `num${best ? ' best' : ''}`, 'data-label': `${k} ${lower ? '↓' : '↑'}` },
          s ? el('span', {}, `${num(s.mean)} ± ${num(s.sd, 2)}`, best ? el('span', { class: 'star' }, ' ★') : null) : '—');
      })));
    if (rows.length === 0) MDD.fill(t, el('tbody', {}, el('tr', {}, el('td', { class: 'empty' }, 'No results yet.'))));
    else MDD.fill(t, el('thead', {}, head), el('tbody', {}, rows));
  }

  function render(c) {
    const t = document.getElementById('table');
    const head = el('tr', {}, el('th', {}, 'job'), el('th', {}, 'kind'), el('th', {}, 'state'), el('th', {}, 'branch'),
      el('th', {}, 'from'), c.columns.map(([k, lower]) => el('th', { class: 'num' }, `${k} ${lower ? '↓' : '↑'}`)));
    const rows = c.rows.map((r) => el('tr', {},
      el('td', { 'data-label': 'job' }, el('span', {}, el('a', { href: `/jobs/${encodeURIComponent(r.job_id)}` }, r.name), el('div', { class: 'muted mono' }, r.job_id))),
      el('td', { 'data-label': 'kind' }, r.kind),
      el('td', { 'data-label': 'state' }, MDD.badge(r.state)),
      el('td', { 'data-label': 'branch' }, r.branch ? MDD.branch(r.branch) : el('span', { class: 'muted' }, 'not trained')),
      el('td', { 'data-label': 'from' }, r.split ? `${r.split} @${r.step}` : '—'),
      c.columns.map(([k, lower]) => el('td', { class: `num${r.best.includes(k) ? ' best' : ''}`, 'data-label': `${k} ${lower ? '↓' : '↑'}` },
        el('span', {}, num(r.metrics[k]), r.best.includes(k) ? el('span', { class: 'star' }, ' ★') : null)))));
    if (rows.length === 0) MDD.fill(t, el('tbody', {}, el('tr', {}, el('td', { class: 'empty' }, 'No jobs to compare.'))));
    else MDD.fill(t, el('thead', {}, head), el('tbody', {}, rows));
    return c.rows.some((r) => ['queued', 'running', 'paused'].includes(r.state));
  }

  let timer = null;
  async function load() {
    clearTimeout(timer);
    try {
      const q = new URLSearchParams({ jobs, sweep, branch: select.value });
      const c = await MDD.api(`/api/compare?${q}`);
      renderSweeps(c);
      renderSummary(c);
      const busy = render(c);
      MDD.setLive(true, `updated ${new Date().toLocaleTimeString()}`);
      if (busy) timer = setTimeout(load, 5000);
    } catch (e) {
      MDD.setLive(false, e.message);
      timer = setTimeout(load, 5000);
    }
  }
  load();
})();
