// The overview page: every job (state, progress, ETA, best validation abs_rel) and every worker (branch,
// state, last heartbeat, speed), polled every two seconds.
'use strict';

(() => {
  const { el, num } = MDD;
  const selected = new Set();
  const POLL_MS = 2000;

  function updateCompareButton() {
    const b = document.getElementById('compare');
    b.disabled = selected.size < 1;
    b.textContent = selected.size ? `Compare selected (${selected.size})` : 'Compare selected';
  }

  document.getElementById('compare').addEventListener('click', () => {
    location.href = `/compare?jobs=${[...selected].map(encodeURIComponent).join(',')}`;
  });

  function jobRow(j) {
    const box = el('input', { type: 'checkbox', 'aria-label': `select ${j.id}`, checked: selected.has(j.id) });
    box.addEventListener('change', () => {
      if (box.checked) selected.add(j.id); else selected.delete(j.id);
      updateCompareButton();
    });
    const best = j.best_val ? el('span', {}, num(j.best_val.abs_rel), ' ', el('span', { class: 'muted' }, `${j.best_val.branch} @${j.best_val.step}`)) : '—';
    return el('tr', {},
      el('td', { 'data-label': 'compare' }, box),
      el('td', { 'data-label': 'job' }, el('span', {}, el('a', { href: `/jobs/${encodeURIComponent(j.id)}` }, j.name), el('div', { class: 'muted mono' }, j.id))),
      el('td', { 'data-label': 'kind' }, j.kind),
      el('td', { 'data-label': 'state' }, el('span', {}, MDD.badge(j.state), j.message ? el('div', { class: 'muted', title: j.message }, j.message.slice(0, 60)) : null)),
      el('td', { 'data-label': 'step' }, el('span', { class: 'progress' }, el('div', { class: 'mono' }, `${j.step} / ${j.steps_total}`), MDD.progressBar(j.step, j.steps_total))),
      el('td', { class: 'num', 'data-label': 'ETA' }, j.eta_s !== null ? MDD.duration(j.eta_s) : '—'),
      el('td', { class: 'num', 'data-label': 'steps/s' }, j.steps_per_s ? num(j.steps_per_s, 3) : '—'),
      el('td', { class: 'num', 'data-label': 'best val abs_rel' }, best),
      el('td', { 'data-label': 'updated' }, MDD.ago(j.updated_ms)));
  }

  function workerRow(w) {
    return el('tr', {},
      el('td', { class: 'mono', 'data-label': 'worker' }, w.id),
      el('td', { 'data-label': 'branch' }, MDD.branch(w.branch)),
      el('td', { 'data-label': 'state' }, MDD.badge(w.state)),
      el('td', { 'data-label': 'job' }, w.job_id ? el('a', { href: `/jobs/${encodeURIComponent(w.job_id)}` }, w.job_id) : '—'),
      el('td', { class: 'num', 'data-label': 'step' }, w.step),
      el('td', { class: 'num', 'data-label': 'last heartbeat' }, `${MDD.duration(w.heartbeat_age_s)} ago`),
      el('td', { class: 'num', 'data-label': 'steps/s' }, w.steps_per_s ? num(w.steps_per_s, 3) : '—'),
      el('td', { 'data-label': 'device' }, `${w.device} · ${w.threads} threads · ${w.hostname}`));
  }

  function render(o) {
    const jobs = [...o.jobs].reverse(); // newest first
    const jt = document.getElementById('jobs');
    const jh = el('tr', {}, el('th', {}, ''), el('th', {}, 'job'), el('th', {}, 'kind'), el('th', {}, 'state'),
      el('th', {}, 'step'), el('th', { class: 'num' }, 'ETA'), el('th', { class: 'num' }, 'steps/s'),
      el('th', { class: 'num' }, 'best val abs_rel'), el('th', {}, 'updated'));
    if (jobs.length === 0) MDD.fill(jt, el('tbody', {}, el('tr', {}, el('td', { class: 'empty' }, 'No jobs yet: submit one with `coordinator submit JOB.toml`.'))));
    else MDD.fill(jt, el('thead', {}, jh), el('tbody', {}, jobs.map(jobRow)));
    const counts = {};
    for (const j of o.jobs) counts[j.state] = (counts[j.state] || 0) + 1;
    document.getElementById('job-count').textContent = Object.entries(counts).map(([s, n]) => `${n} ${s}`).join(' · ');

    const wt = document.getElementById('workers');
    const wh = el('tr', {}, el('th', {}, 'worker'), el('th', {}, 'branch'), el('th', {}, 'state'), el('th', {}, 'job'),
      el('th', { class: 'num' }, 'step'), el('th', { class: 'num' }, 'last heartbeat'), el('th', { class: 'num' }, 'steps/s'),
      el('th', {}, 'device'));
    if (o.workers.length === 0) MDD.fill(wt, el('tbody', {}, el('tr', {}, el('td', { class: 'empty' }, 'No worker has registered.'))));
    else MDD.fill(wt, el('thead', {}, wh), el('tbody', {}, o.workers.map(workerRow)));
    const live = o.workers.filter((w) => w.state !== 'lost').length;
    document.getElementById('worker-count').textContent = `${live} live of ${o.workers.length}`;
    updateCompareButton();
  }

  async function poll() {
    try {
      render(await MDD.api('/api/overview'));
      MDD.setLive(true, `updated ${new Date().toLocaleTimeString()}`);
    } catch (e) {
      MDD.setLive(false, e.message);
    }
    setTimeout(poll, POLL_MS);
  }
  poll();
})();
