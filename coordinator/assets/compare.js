// The comparison page: one row of final metrics per job (an ablation), the best value of each column marked;
// refreshed every five seconds while jobs are still training.
'use strict';

(() => {
  const { el, num } = MDD;
  const params = new URLSearchParams(location.search);
  const jobs = params.get('jobs') || '';
  const select = document.getElementById('branch');
  select.value = params.get('branch') || 'final';
  select.addEventListener('change', () => {
    params.set('branch', select.value);
    history.replaceState(null, '', `?${params}`);
    load();
  });
  document.getElementById('what').textContent = jobs ? jobs.split(',').join(', ') : 'every job';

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
      const q = new URLSearchParams({ jobs, branch: select.value });
      const busy = render(await MDD.api(`/api/compare?${q}`));
      MDD.setLive(true, `updated ${new Date().toLocaleTimeString()}`);
      if (busy) timer = setTimeout(load, 5000);
    } catch (e) {
      MDD.setLive(false, e.message);
      timer = setTimeout(load, 5000);
    }
  }
  load();
})();
