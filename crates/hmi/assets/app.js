// Tandem cell HMI: the live views and the operator commands.
// Plain JavaScript, no build step. Data is only ever written with
// textContent / setAttribute, never as HTML.
'use strict';

const SVG = 'http://www.w3.org/2000/svg';
const STATUSES = ['planned', 'active', 'done', 'needs_inspection', 'skipped', 'scrapped', 'reference'];
const STATUS_TEXT = {
  planned: 'planned', active: 'active', done: 'done',
  needs_inspection: 'needs inspection', skipped: 'skipped', scrapped: 'scrapped', reference: 'reference',
};
// What each journal step is, for the header; referencing and the
// pressure-foot change are journaled on the hole they come before.
const STEP_TEXT = {
  approach: 'approaching (rail and arm travel)', reference: 'referencing the datum holes',
  foot_change: 'changing the pressure feet', normal: 'measuring the normal', clamp: 'clamping',
  drill: 'drilling', countersink: 'countersinking', insert: 'inserting the fastener',
  rivet: 'riveting', unclamp: 'unclamping',
};
const BEFORE_HOLE = ['reference', 'foot_change'];
// What the cell does when neither a step nor a phase is published.
const STATE_NOW = {
  idle: 'waiting for Start', running: 'between holes', holding: 'finishing the hole in progress',
  held: 'held between holes', aborting: 'going to the safe state', aborted: 'aborted',
  finished: 'job ended', faulted: 'stopped on a fault',
};
// What the operator can do next, for a cell that is not running on.
const CONTINUE = 'Clear the cause, then continue the job from its journal: '
  + '`tandem demo --resume DIR` for a demo (DIR is its --out), or the same `tandem run` again. '
  + 'Holes done are not drilled again; a hole whose drilling had begun is marked needs inspection.';
const CONTINUE_JOB = 'Clear the cause, then choose the same program and panel serial again under next job: '
  + 'the job continues from the panel\'s journal. Holes done are not drilled again; a hole whose drilling had begun is marked needs inspection.';
const NEXT = {
  holding: 'The hole in progress is being finished; the cell then holds between holes. Resume continues, Abort ends the run.',
  held: 'Press Resume to go on with the next hole, or Abort to end the run in the safe state (the job stays resumable from its journal).',
  aborting: 'The cell is going to its safe state.',
  aborted: 'The run was aborted; the cell is stopped in its safe state with all outputs off. ' + CONTINUE,
  faulted: 'The cell stopped itself on a fault, in its safe state with all outputs off. ' + CONTINUE,
};
// Which commands apply in which state (the hub's state machine).
const ALLOWED = {
  start: ['idle'],
  hold: ['running'],
  resume: ['held', 'holding'],
  abort: ['idle', 'running', 'holding', 'held'],
};
const ROBOT_COLOURS = { 1: '#1f6fd1', 2: '#d9730d' };

const hmi = {
  snap: null,       // the merged snapshot
  me: null,         // {user, role} or null
  holeNodes: [],    // the hole map's circles, in the order of snap.holes
  cellHoleNodes: [],
  journalRows: [],
  journalTimer: null,
  journalError: '',
  holeRecord: null, // the journal row of the hole whose details are open
};

function $(id) { return document.getElementById(id); }

// A broken page must say so: script errors and anything the
// Content-Security-Policy blocked are shown in a banner.
hmi.errors = [];
function pageError(text) {
  hmi.errors.push(text);
  const e = $('page-error');
  if (e) { e.textContent = 'page error: ' + text; e.hidden = false; }
}
window.addEventListener('error', (ev) => pageError(ev.message || String(ev)));
window.addEventListener('unhandledrejection', (ev) => pageError(String(ev.reason)));
document.addEventListener('securitypolicyviolation', (ev) =>
  pageError(`blocked by the Content-Security-Policy: ${ev.violatedDirective} ${ev.blockedURI}`));

function el(tag, attrs, text) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined && text !== null) e.textContent = String(text);
  return e;
}

function svg(tag, attrs, text) {
  const e = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, String(v));
  if (text !== undefined && text !== null) e.textContent = String(text);
  return e;
}

function clear(node) { while (node.firstChild) node.removeChild(node.firstChild); }

// A position: "–" while unknown (null: NaN in the snapshot).
function pos(v, digits) {
  return typeof v === 'number' && isFinite(v) ? v.toFixed(digits) : '–';
}

function fmt(v, digits) {
  if (v === null || v === undefined) return '';
  if (typeof v === 'number') return Number.isInteger(v) ? String(v) : v.toFixed(digits === undefined ? 3 : digits);
  return String(v);
}

function timeText(us) {
  if (!us) return '';
  const d = new Date(us / 1000);
  return d.toLocaleTimeString([], { hour12: false }) + '.' + String(d.getMilliseconds()).padStart(3, '0');
}

// ---------------------------------------------------------------- live feed

function connect() {
  const scheme = location.protocol === 'https:' ? 'wss://' : 'ws://';
  const ws = new WebSocket(scheme + location.host + '/ws');
  ws.onopen = () => setLink(true);
  ws.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch (e) { return; }
    onMessage(msg);
  };
  ws.onclose = () => {
    setLink(false);
    setTimeout(connect, 1000);
  };
}

function setLink(up) {
  const l = $('link');
  l.textContent = up ? 'live' : 'offline';
  l.className = 'lamp ' + (up ? 'ok' : 'off');
}

function onMessage(msg) {
  const type = msg.type;
  delete msg.type;
  if (type === 'snapshot' || hmi.snap === null) {
    hmi.snap = msg;
    buildHoleMap();
    render(Object.keys(msg));
  } else if (type === 'update') {
    Object.assign(hmi.snap, msg);
    // A new job brings its own holes.
    if ('holes' in msg) buildHoleMap();
    render(Object.keys(msg));
  }
}

// Re-draws what the changed keys touch.
function render(keys) {
  const k = new Set(keys);
  const any = (...names) => names.some((n) => k.has(n));
  renderHeader();
  if (any('hole_status', 'current_hole', 'holes', 'alarms')) renderHoles();
  if (any('robots', 'rails', 'panel_origin_mm', 'panel_outline_mm', 'holes', 'hole_status', 'state')) renderCell();
  if (any('robots', 'state')) renderRobots();
  if (any('response_ms')) renderResponse();
  if (any('calibration')) renderCalibration();
  if (any('alarms')) renderAlarms();
  if (any('state', 'counts', 'current_hole', 'holes')) scheduleJournal();
  if (hmi.holeShown && any('hole_status', 'current_step')) scheduleHole();
  if (any('state')) loadAudit();
}

// ---------------------------------------------------------------- header

function renderHeader() {
  const s = hmi.snap;
  const st = $('state');
  st.textContent = s.state;
  st.className = 'state state-' + s.state;
  $('message').textContent = s.message || '';
  $('message').title = s.message || '';
  renderNext(s);
  $('program').textContent = s.program || (s.program_loaded ? '(unnamed)' : 'none loaded');
  renderNow(s);
  renderProgress(s);
  renderJob(s);
  renderSummary(s);
  // A command's answer is stale once the job has ended.
  if (hmi.shownState !== s.state && ['finished', 'aborted', 'faulted'].includes(s.state)) {
    $('command-result').textContent = '';
    $('command-result').className = '';
    $('job-result').textContent = '';
    $('job-result').className = '';
  }
  hmi.shownState = s.state;
  const c = s.counts || {};
  $('counts').textContent = `${c.done || 0} / ${c.total || 0} done · ${c.needs_inspection || 0} to inspect · ${c.skipped || 0} skipped${c.scrapped ? ` · ${c.scrapped} scrapped` : ''}`;
  safetyLamp('estop', s.emergency_stop, 'emergency stop', 'pressed', 'released');
  safetyLamp('guard', s.guard_open, 'safety door or light curtain', 'open', 'closed');
  lamp('pstop', s.protective_stop === true, 'warn');
  const mode = $('mode');
  if (typeof s.operational_mode === 'string') {
    mode.textContent = s.operational_mode;
    mode.className = 'lamp mode';
    mode.title = 'operational mode';
  } else {
    mode.textContent = 'mode: unknown';
    mode.className = 'lamp unknown';
    mode.title = 'operational mode: unknown (no robot status has reported it yet)';
  }
  $('seq').textContent = `seq ${s.seq} · changed ${timeText(s.changed_at_us)}`;
  renderButtons();
}

// A duration in seconds as "1 h 05 min", "4 min 10 s" or "12 s".
function durationText(sec) {
  if (typeof sec !== 'number' || !isFinite(sec) || sec < 0) return '–';
  const t = Math.round(sec);
  const h = Math.floor(t / 3600), m = Math.floor((t % 3600) / 60), x = t % 60;
  if (h > 0) return `${h} h ${String(m).padStart(2, '0')} min`;
  if (m > 0) return `${m} min ${String(x).padStart(2, '0')} s`;
  return `${x} s`;
}

// Remaining time and ETA while a job runs, from the runner's estimate.
function renderProgress(s) {
  const p = s.progress;
  $('progress').hidden = !p;
  if (!p) return;
  $('remaining').textContent = `${durationText(p.remaining_s)} (${p.remaining_holes} holes${p.measured ? '' : ', planned'})`;
  $('eta').textContent = p.remaining_holes === 0 ? '–'
    : new Date(p.eta_us / 1000).toLocaleTimeString([], { hour12: false, hour: '2-digit', minute: '2-digit' });
}

const FINAL = ['finished', 'aborted', 'faulted'];

// The next job's choice: offered when the cell has programs to choose from
// and no job loaded (idle before any, or the last one ended).
function renderJob(s) {
  const offered = Array.isArray(s.programs_offered) ? s.programs_offered : [];
  const free = FINAL.includes(s.state) || (s.state === 'idle' && !s.program_loaded);
  $('job').hidden = offered.length === 0 || !free;
  const sel = $('job-program');
  const names = Array.from(sel.options).map((o) => o.value);
  if (names.join('\n') !== offered.join('\n')) {
    const keep = sel.value;
    clear(sel);
    for (const name of offered) sel.appendChild(el('option', { value: name }, name));
    if (offered.includes(keep)) sel.value = keep;
  }
  const operator = hmi.me && hmi.me.role === 'operator';
  $('job-load').disabled = !operator;
  $('job-load').title = !hmi.me ? 'log in as an operator to load a job'
    : operator ? '' : `${hmi.me.user} is a viewer: loading a job needs the operator role`;
}

async function loadJob(ev) {
  ev.preventDefault();
  const out = $('job-result');
  const program = $('job-program').value;
  const serial = $('job-serial').value;
  out.textContent = 'loading…';
  out.className = '';
  try {
    const r = await postJson('/api/job', { program, panel_serial: serial });
    if (r.ok) {
      out.textContent = r.data.job;
      out.className = 'ok';
      $('job-serial').value = '';
      $('command-result').textContent = `job loaded: press Start`;
      $('command-result').className = 'ok';
    } else {
      out.textContent = r.data.error || `job refused (HTTP ${r.status})`;
      out.className = 'refused';
      if (r.status === 401) setMe(null);
    }
  } catch (e) {
    out.textContent = `job not sent: ${e}`;
    out.className = 'refused';
  }
  loadAudit();
}

function meanMaxText(m, unit, digits) {
  return m ? `${m.mean.toFixed(digits)} / ${m.max.toFixed(digits)} ${unit}` : '–';
}

// The last run's summary, shown from its end until the next job loads.
function renderSummary(s) {
  const r = s.summary;
  $('summary').hidden = !r;
  if (!r) return;
  $('summary-outcome').textContent = r.outcome;
  const dl = $('summary-numbers');
  clear(dl);
  const c = r.counts || {};
  const rows = [
    ['holes', `${c.done || 0} done of ${c.total || 0}, ${c.needs_inspection || 0} to inspect, ${c.skipped || 0} skipped, ${c.scrapped || 0} scrapped`],
    ['worked this run', r.holes_worked],
    ['wall time', durationText(r.wall_s)],
    ['cycle time mean / max', r.cycle_s ? `${r.cycle_s.mean.toFixed(1)} / ${r.cycle_s.max.toFixed(1)} s` : '–'],
    ['response mean / max', meanMaxText(r.response_ms, 'ms', 2)],
    ['master position mean / max', meanMaxText(r.master_position_mm, 'mm', 3)],
    ['slave position mean / max', meanMaxText(r.slave_position_mm, 'mm', 3)],
    ['coaxiality mean / max', meanMaxText(r.coaxiality_mm, 'mm', 3)],
    ['accuracy from', r.accuracy_source],
  ];
  for (const [k, v] of rows) {
    const d = el('div');
    d.appendChild(el('dt', {}, k));
    d.appendChild(el('dd', {}, v));
    dl.appendChild(d);
  }
}

// The whole message and what to do next, for a cell held, aborted or faulted.
function renderNext(s) {
  const next = NEXT[s.state];
  $('next').hidden = !next;
  $('next').className = 'next next-' + s.state;
  $('next-message').textContent = next ? (s.message || `the cell is ${s.state}`) : '';
  // With jobs on offer, the same panel chosen again continues its journal.
  const offered = Array.isArray(s.programs_offered) && s.programs_offered.length > 0;
  $('next-action').textContent = offered && ['aborted', 'faulted'].includes(s.state)
    ? next.replace(CONTINUE, CONTINUE_JOB) : (next || '');
}

// The current phase, always: the runner's phase text, else the journal
// step with its hole, else what the state means.
function renderNow(s) {
  let text, at = '', hole = '';
  if (s.phase) {
    text = s.phase;
  } else if (s.current_step && !['finished', 'aborted', 'faulted'].includes(s.state)) {
    text = STEP_TEXT[s.current_step] || s.current_step;
    if (s.current_hole) {
      at = BEFORE_HOLE.includes(s.current_step) ? 'before' : 'at';
      hole = s.current_hole;
    }
  } else if (s.state === 'idle' && !s.program_loaded) {
    text = 'waiting for a job: choose the program and the panel serial';
  } else {
    text = STATE_NOW[s.state] || s.state;
  }
  $('phase').textContent = text;
  $('at-hole').textContent = at;
  $('current-hole').textContent = hole;
  $('now').title = hole ? `${text} ${at} hole ${hole}` : text;
}

function lamp(id, on, cls) {
  $(id).className = 'lamp ' + (on ? cls : 'off');
}

// A safety input: lit when active, dark when known inactive, grey
// "unknown" before the cell has read it (null): never shown as healthy then.
function safetyLamp(id, value, what, onText, offText) {
  const l = $(id);
  const label = l.dataset.label;
  if (value === true || value === false) {
    l.textContent = label;
    l.className = 'lamp ' + (value ? 'alarm' : 'ok');
    l.title = `${what}: ${value ? onText : offText}`;
  } else {
    l.textContent = `${label}: unknown`;
    l.className = 'lamp unknown';
    l.title = `${what}: unknown (the safety PLC's input has not been read yet)`;
  }
}

function renderButtons() {
  const operator = hmi.me && hmi.me.role === 'operator';
  const state = hmi.snap ? hmi.snap.state : null;
  const offered = hmi.snap && Array.isArray(hmi.snap.programs_offered) && hmi.snap.programs_offered.length > 0;
  const noJob = offered && !hmi.snap.program_loaded;
  for (const b of document.querySelectorAll('button.cmd')) {
    const cmd = b.dataset.command;
    const applies = state !== null && ALLOWED[cmd].includes(state) && !noJob;
    b.disabled = !(operator && applies);
    b.title = !hmi.me ? 'log in as an operator to command the cell'
      : !operator ? `${hmi.me.user} is a viewer: commands need the operator role`
        : applies ? '' : noJob ? 'no job loaded: choose a program and the panel serial under next job'
          : `not while the cell is ${state}`;
  }
}

// ---------------------------------------------------------------- hole map

function extent(points) {
  let minX = Infinity, minY = Infinity, maxX = -Infinity, maxY = -Infinity;
  for (const [x, y] of points) {
    minX = Math.min(minX, x); maxX = Math.max(maxX, x);
    minY = Math.min(minY, y); maxY = Math.max(maxY, y);
  }
  if (!isFinite(minX)) return null;
  return { minX, minY, maxX, maxY, w: maxX - minX, h: maxY - minY };
}

// The two panel axes the holes spread over most (a panel standing between
// the rails spreads over y and z), widest first: the map's right and up.
function mapAxes(holes) {
  const range = [0, 1, 2].map((a) => {
    let lo = Infinity, hi = -Infinity;
    for (const h of holes) { lo = Math.min(lo, h.position_mm[a]); hi = Math.max(hi, h.position_mm[a]); }
    return isFinite(lo) ? hi - lo : 0;
  });
  const order = [0, 1, 2].sort((a, b) => (range[b] - range[a]) || (a - b));
  return order[1] === undefined ? [0, 1] : [order[0], order[1]];
}

// The marks' radius and the closest distance between two holes.
function holeSpacing(pts, box) {
  const size = Math.max(box.w, box.h, 1);
  let min = Infinity;
  if (pts.length > 1 && pts.length <= 600) {
    for (let i = 0; i < pts.length; i++) {
      for (let j = i + 1; j < pts.length; j++) {
        const d = Math.hypot(pts[i][0] - pts[j][0], pts[i][1] - pts[j][1]);
        if (d > 0 && d < min) min = d;
      }
    }
  }
  const r = isFinite(min) ? Math.min(size * 0.03, min * 0.32) : size * 0.012;
  return { r: Math.max(r, size * 0.002), min: isFinite(min) ? min : size };
}

function statusOf(i) {
  const s = hmi.snap;
  const st = (s.hole_status || [])[i];
  if (st) return st;
  const h = s.holes[i];
  return h && h.reference ? 'reference' : 'planned';
}

function buildHoleMap() {
  const map = $('hole-map');
  clear(map);
  hmi.holeNodes = [];
  hmi.mapView = null;
  hmi.mapFull = null;
  const holes = hmi.snap.holes || [];
  const [ax, ay] = mapAxes(holes);
  const pts = holes.map((h) => [h.position_mm[ax], h.position_mm[ay]]);
  const box = extent(pts);
  if (!box) {
    map.setAttribute('viewBox', '0 0 400 120');
    map.appendChild(svg('text', { x: 200, y: 60, class: 'empty', 'text-anchor': 'middle' }, 'no program loaded'));
    return;
  }
  const { r, min } = holeSpacing(pts, box);
  const pad = r * 4;
  $('hole-axes').textContent = `panel frame: ${'xyz'[ax]} to the right, ${'xyz'[ay]} up`;
  hmi.mapFull = { x: box.minX - pad, y: -box.maxY - pad, w: box.w + 2 * pad, h: box.h + 2 * pad };
  hmi.mapView = { ...hmi.mapFull };
  map.setAttribute('preserveAspectRatio', 'xMidYMid meet');
  map.appendChild(svg('rect', {
    x: box.minX - pad / 2, y: -box.maxY - pad / 2, width: box.w + pad, height: box.h + pad,
    class: 'panel-outline', rx: r,
  }));
  // Ids where they fit side by side; else only the current hole's.
  const font = r * 1.1;
  const longest = holes.reduce((n, h) => Math.max(n, h.id.length), 0);
  const fits = holes.length <= 120 && longest * 0.62 * font <= min * 0.9;
  holes.forEach((h, i) => {
    const g = svg('g', { class: 'hole', 'data-id': h.id, 'data-index': i });
    const [x, y] = pts[i];
    let shape;
    if (h.reference) {
      shape = svg('rect', { x: x - r, y: -y - r, width: 2 * r, height: 2 * r, transform: `rotate(45 ${x} ${-y})` });
    } else {
      shape = svg('circle', { cx: x, cy: -y, r });
    }
    shape.setAttribute('class', 'mark');
    g.appendChild(shape);
    // Drilled from side 2: a white dot in the mark (side 1: plain).
    if (h.side === 2) g.appendChild(svg('circle', { cx: x, cy: -y, r: r * 0.4, class: 'side-dot' }));
    g.appendChild(svg('circle', { cx: x, cy: -y, r: r * 1.7, class: 'ring' }));
    const tip = svg('title', {}, `${h.id} (side ${h.side})`);
    g.appendChild(tip);
    g.appendChild(svg('text', { x, y: -y - r * 1.9, class: 'hole-label' + (fits ? '' : ' optional'), 'font-size': font, 'text-anchor': 'middle' }, h.id));
    map.appendChild(g);
    hmi.holeNodes.push({ g, tip, h });
  });
  map.appendChild(svg('g', { id: 'hole-scale', class: 'scale' }));
  buildLegend();
  applyMapView();
}

// ---------------------------------------------------------------- hole map: zoom, scale, hover

// The map's visible region in panel millimetres and its pixels per mm
// (the viewBox is fitted into the element, centred).
function mapRegion() {
  const map = $('hole-map');
  const v = hmi.mapView;
  const W = Math.max(map.clientWidth, 1), H = Math.max(map.clientHeight, 1);
  const k = Math.min(W / v.w, H / v.h);
  const w = W / k, h = H / k;
  return { x: v.x - (w - v.w) / 2, y: v.y - (h - v.h) / 2, w, h, k };
}

function applyMapView() {
  const v = hmi.mapView;
  if (!v) return;
  const map = $('hole-map');
  map.setAttribute('viewBox', `${v.x} ${v.y} ${v.w} ${v.h}`);
  // The scale bar: a round length about 120 px long, bottom left.
  const g = $('hole-scale');
  if (!g) return;
  clear(g);
  const reg = mapRegion();
  const mm = niceStep(120 / reg.k, 1);
  const x0 = reg.x + 14 / reg.k, y0 = reg.y + reg.h - 14 / reg.k;
  g.appendChild(svg('line', { x1: x0, y1: y0, x2: x0 + mm, y2: y0, class: 'scale-bar', 'data-mm': mm }));
  for (const x of [x0, x0 + mm]) {
    g.appendChild(svg('line', { x1: x, y1: y0 - 4 / reg.k, x2: x, y2: y0 + 4 / reg.k, class: 'scale-bar' }));
  }
  g.appendChild(svg('text', { x: x0 + mm / 2, y: y0 - 6 / reg.k, 'text-anchor': 'middle', 'font-size': 11 / reg.k, class: 'scale-label' },
    mm >= 1000 ? `${mm / 1000} m` : `${mm} mm`));
  $('zoom-level').textContent = `${Math.round((hmi.mapFull.w / v.w) * 100)} %`;
}

// Zooms by `factor` about the point (cx, cy) in panel millimetres (the
// view's centre by default), between the whole panel and 40 times.
function zoomMap(factor, cx, cy) {
  const v = hmi.mapView, full = hmi.mapFull;
  if (!v) return;
  const w = Math.min(full.w, Math.max(full.w / 40, v.w / factor));
  const f = v.w / w;
  const px = cx === undefined ? v.x + v.w / 2 : cx;
  const py = cy === undefined ? v.y + v.h / 2 : cy;
  hmi.mapView = { x: px - (px - v.x) / f, y: py - (py - v.y) / f, w, h: v.h / f };
  if (w >= full.w) hmi.mapView = { ...full };
  applyMapView();
}

// The panel millimetres under a mouse event.
function mapPoint(ev) {
  const m = $('hole-map').getScreenCTM();
  if (!m) return [undefined, undefined];
  const p = new DOMPoint(ev.clientX, ev.clientY).matrixTransform(m.inverse());
  return [p.x, p.y];
}

function initMapControls() {
  const map = $('hole-map');
  $('zoom-in').addEventListener('click', () => zoomMap(1.5));
  $('zoom-out').addEventListener('click', () => zoomMap(1 / 1.5));
  $('zoom-fit').addEventListener('click', () => { if (hmi.mapFull) { hmi.mapView = { ...hmi.mapFull }; applyMapView(); } });
  map.addEventListener('wheel', (ev) => {
    if (!hmi.mapView) return;
    ev.preventDefault();
    const [x, y] = mapPoint(ev);
    zoomMap(ev.deltaY < 0 ? 1.25 : 0.8, x, y);
  }, { passive: false });
  // Dragging pans a zoomed map.
  let drag = null;
  map.addEventListener('mousedown', (ev) => { if (hmi.mapView) drag = { x: ev.clientX, y: ev.clientY, v: { ...hmi.mapView } }; });
  window.addEventListener('mouseup', () => { drag = null; });
  map.addEventListener('mousemove', (ev) => {
    if (drag && ev.buttons === 1) {
      const k = mapRegion().k;
      hmi.mapView = { ...drag.v, x: drag.v.x - (ev.clientX - drag.x) / k, y: drag.v.y - (ev.clientY - drag.y) / k };
      applyMapView();
    }
    moveTip(ev);
  });
  map.addEventListener('click', (ev) => {
    const g = ev.target.closest && ev.target.closest('g.hole');
    if (g) showHole(g.dataset.id);
  });
  map.addEventListener('mouseover', (ev) => {
    const g = ev.target.closest && ev.target.closest('g.hole');
    if (g) showTip(g, ev);
  });
  map.addEventListener('mouseout', (ev) => {
    const g = ev.target.closest && ev.target.closest('g.hole');
    if (g && !(ev.relatedTarget && g.contains(ev.relatedTarget))) $('hole-tip').hidden = true;
  });
  window.addEventListener('resize', applyMapView);
}

// The hover tip: the hole's id, side and state.
function showTip(g, ev) {
  const i = Number(g.dataset.index);
  const node = hmi.holeNodes[i];
  if (!node) return;
  const tip = $('hole-tip');
  tip.textContent = node.tip.textContent;
  tip.hidden = false;
  moveTip(ev);
}

function moveTip(ev) {
  const tip = $('hole-tip');
  if (tip.hidden) return;
  const box = $('view-holes').getBoundingClientRect();
  tip.style.left = `${ev.clientX - box.left + 12}px`;
  tip.style.top = `${ev.clientY - box.top + 12}px`;
}

function buildLegend() {
  const legend = $('hole-legend');
  clear(legend);
  for (const st of STATUSES) {
    const item = el('span', { class: 'legend-item' });
    const sw = el('span', { class: 'swatch status-' + st });
    item.appendChild(sw);
    item.appendChild(el('span', { 'data-status': st }, STATUS_TEXT[st]));
    legend.appendChild(item);
  }
  for (const side of [1, 2]) {
    const item = el('span', { class: 'legend-item side', 'data-side': side });
    item.appendChild(el('span', { class: 'swatch side-' + side }));
    item.appendChild(el('span', {}, `drilled from side ${side}${side === 2 ? ' (white dot)' : ''}`));
    legend.appendChild(item);
  }
}

function renderHoles() {
  const s = hmi.snap;
  // Holes with an active alarm (the hole worked when it was raised).
  const alarmed = new Map();
  for (const a of s.alarms || []) if (a.state === 'active' && a.hole) alarmed.set(a.hole, a.text);
  hmi.holeNodes.forEach(({ g, tip, h }, i) => {
    const st = statusOf(i);
    g.setAttribute('class', 'hole status-' + st + (s.current_hole === h.id ? ' current' : '')
      + (alarmed.has(h.id) ? ' alarmed' : ''));
    g.setAttribute('data-status', st);
    tip.textContent = `${h.id} (side ${h.side}): ${STATUS_TEXT[st] || st}`
      + (s.current_hole === h.id && s.current_step ? `, step ${s.current_step}` : '')
      + (alarmed.has(h.id) ? ` · alarm: ${alarmed.get(h.id)}` : '');
  });
  const counts = {};
  hmi.holeNodes.forEach((_, i) => { const st = statusOf(i); counts[st] = (counts[st] || 0) + 1; });
  for (const span of document.querySelectorAll('#hole-legend [data-status]')) {
    const st = span.dataset.status;
    span.textContent = `${STATUS_TEXT[st]} ${counts[st] || 0}`;
  }
}

// ---------------------------------------------------------------- cell view

function renderCell() {
  const s = hmi.snap;
  const map = $('cell-map');
  clear(map);
  // Drawn in pixels (the world is metres wide, the labels must stay legible).
  const W = Math.max(map.clientWidth, 200), H = Math.max(map.clientHeight, 150);
  map.setAttribute('viewBox', `0 0 ${W} ${H}`);
  const rails = s.rails || [];
  const holes = s.holes || [];
  const origin = s.panel_origin_mm || [0, 0];
  if (rails.length === 0) {
    map.appendChild(svg('text', { x: W / 2, y: H / 2, class: 'empty', 'text-anchor': 'middle' }, 'no rail data yet'));
    return;
  }
  // Seen from above, turned so that the rails run left to right (the
  // drawing's long side): world (x, y) turned by minus the first rail's angle.
  const theta = Math.atan2(rails[0].direction[1], rails[0].direction[0]);
  const c = Math.cos(-theta), sn = Math.sin(-theta);
  const turn = ([x, y]) => [x * c - y * sn, x * sn + y * c];
  const railEnds = rails.map((r) => [r.origin_mm, [r.origin_mm[0] + r.direction[0] * r.length_mm, r.origin_mm[1] + r.direction[1] * r.length_mm]].map(turn));
  const holePts = holes.map((h) => turn([h.position_mm[0] + origin[0], h.position_mm[1] + origin[1]]));
  // The panel's outline from above when published (its true size), else
  // the extent of its holes, said so.
  const outline = (s.panel_outline_mm || []).map(turn);
  const panelBox = extent(holePts);
  const box = extent(railEnds.flat().concat(holePts, outline));
  const margin = 48;
  const k = Math.min((W - 2 * margin) / Math.max(box.w, 1), (H - 2 * margin) / Math.max(box.h, 1));
  const cx = (box.minX + box.maxX) / 2, cy = (box.minY + box.maxY) / 2;
  const px = (x) => W / 2 + (x - cx) * k;
  const py = (y) => H / 2 - (y - cy) * k;
  const mid = py(cy);
  if (outline.length >= 3) {
    map.appendChild(svg('polygon', {
      points: outline.map(([x, y]) => `${px(x).toFixed(1)},${py(y).toFixed(1)}`).join(' '),
      class: 'cell-panel', 'data-outline': 'true',
    }));
    const ob = extent(outline);
    map.appendChild(svg('text', { x: px(ob.maxX) + 4, y: py(ob.minY), class: 'cell-label muted' }, 'panel'));
  }
  if (panelBox) {
    const m = 6;
    if (outline.length < 3) {
      map.appendChild(svg('rect', {
        x: px(panelBox.minX) - m, y: py(panelBox.maxY) - m,
        width: panelBox.w * k + 2 * m, height: panelBox.h * k + 2 * m, class: 'cell-panel extent',
      }));
      map.appendChild(svg('text', { x: px(panelBox.maxX) + m + 4, y: py(panelBox.minY) + m, class: 'cell-label muted' },
        'panel: the extent of its holes (outline not published)'));
    }
    holes.forEach((h, i) => {
      map.appendChild(svg('circle', { cx: px(holePts[i][0]), cy: py(holePts[i][1]), r: 2.5, class: 'cell-hole status-' + statusOf(i) }));
    });
  }
  // The scale: a round length about 120 px long, bottom left.
  const mm = niceStep(120 / k, 1);
  const sx = 12, sy = H - 12;
  const scale = svg('g', { id: 'cell-scale', class: 'scale' });
  scale.appendChild(svg('line', { x1: sx, y1: sy, x2: sx + mm * k, y2: sy, class: 'scale-bar', 'data-mm': mm }));
  scale.appendChild(svg('text', { x: sx + (mm * k) / 2, y: sy - 6, 'text-anchor': 'middle', class: 'cell-label' },
    mm >= 1000 ? `${mm / 1000} m` : `${mm} mm`));
  map.appendChild(scale);
  rails.forEach((r, i) => {
    const [[ox, oy], [ex, ey]] = railEnds[i];
    map.appendChild(svg('line', { x1: px(ox), y1: py(oy), x2: px(ex), y2: py(ey), class: 'rail' }));
    // Labels on the side away from the panel.
    const outward = py(oy) <= mid ? -1 : 1;
    map.appendChild(svg('text', { x: Math.min(px(ox), px(ex)), y: py(oy) + outward * 16 + 4, class: 'cell-label muted' },
      `rail ${i + 1} · ${(r.length_mm / 1000).toFixed(1)} m`));
    const robot = (s.robots || [])[i];
    if (!robot) return;
    const known = typeof robot.e1_mm === 'number' && isFinite(robot.e1_mm);
    const colour = ROBOT_COLOURS[robot.address] || '#555';
    const role = robot.role ? ` ${robot.role}` : '';
    if (!known) {
      // Not drawn at a made-up place: named beside its rail until known.
      const g = svg('g', { class: 'robot unknown', 'data-address': robot.address });
      g.appendChild(svg('text', { x: Math.max(px(ox), px(ex)) - 4, y: py(oy) + outward * 16 + 4, 'text-anchor': 'end', class: 'cell-label' },
        `robot ${robot.address}${role} · E1 –`));
      g.appendChild(svg('title', {}, `robot ${robot.address}: position not known yet`));
      map.appendChild(g);
      return;
    }
    const e1 = Math.min(Math.max(robot.e1_mm, 0), r.length_mm);
    const [wx, wy] = turn([r.origin_mm[0] + r.direction[0] * e1, r.origin_mm[1] + r.direction[1] * e1]);
    const rx = px(wx), ry = py(wy);
    const g = svg('g', { class: 'robot' + (robot.connected ? '' : ' disconnected') + (robot.moving ? ' moving' : ''), 'data-address': robot.address });
    g.appendChild(svg('circle', { cx: rx, cy: ry, r: 13, fill: colour, class: 'robot-base' }));
    g.appendChild(svg('text', { x: rx, y: ry + 5, 'text-anchor': 'middle', class: 'robot-id' }, robot.address));
    g.appendChild(svg('text', { x: rx, y: ry + outward * 22 + (outward > 0 ? 10 : 0), 'text-anchor': 'middle', class: 'cell-label' },
      `robot ${robot.address}${role} · E1 ${robot.e1_mm.toFixed(0)} mm`));
    g.appendChild(svg('title', {}, `robot ${robot.address}: ${linkText(robot)[0]}${role}, E1 ${robot.e1_mm.toFixed(1)} mm`));
    map.appendChild(g);
  });
}

// ---------------------------------------------------------------- robots

// After a normal end (finished, or aborted by an operator) the robots'
// links close as the job ends: not a failure.
function endedNormally() {
  return hmi.snap && ['finished', 'aborted'].includes(hmi.snap.state);
}

// A robot's link as the operator should read it: [text, class, title].
function linkText(r) {
  if (r.connected) return ['connected', 'ok', ''];
  if (endedNormally()) return ['job ended', 'neutral', r.status ? `last: ${r.status}` : ''];
  return ['not connected', 'bad', r.status || ''];
}

function renderRobots() {
  const body = $('robots').tBodies[0];
  clear(body);
  const ended = endedNormally();
  for (const r of hmi.snap.robots || []) {
    const tr = el('tr', { 'data-address': r.address });
    tr.appendChild(el('td', {}, `robot ${r.address}`));
    const [link, cls, tip] = linkText(r);
    tr.appendChild(el('td', { class: 'link ' + cls, title: tip }, link));
    tr.appendChild(el('td', {}, r.role || '–'));
    tr.appendChild(el('td', { class: 'num' }, pos(r.e1_mm, 1)));
    for (const a of r.joints_deg || []) tr.appendChild(el('td', { class: 'num' }, pos(a, 2)));
    tr.appendChild(el('td', {}, r.moving ? 'moving' : 'still'));
    tr.appendChild(el('td', { class: 'num' }, `${Math.round(r.speed_override * 100)} %`));
    // The last controller text is stale once the job has ended: kept in
    // the link's tooltip, not shown as the robot's status.
    tr.appendChild(el('td', { class: 'status-text' }, ended ? '' : (r.status || '')));
    body.appendChild(tr);
  }
}

// ---------------------------------------------------------------- charts

function niceStep(range, ticks) {
  const raw = range / Math.max(ticks, 1);
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const n = raw / mag;
  return (n < 1.5 ? 1 : n < 3 ? 2 : n < 7 ? 5 : 10) * mag;
}

// Axes of a chart W x H in px with margins; returns the plot box.
function axes(node, W, H, yMax, yLabel, xLabel, right) {
  node.setAttribute('viewBox', `0 0 ${W} ${H}`);
  const m = { l: 52, r: right || 12, t: 12, b: 40 };
  const box = { x0: m.l, y0: m.t, x1: W - m.r, y1: H - m.b };
  const step = niceStep(yMax, 5);
  for (let v = 0; v <= yMax + 1e-9; v += step) {
    const y = box.y1 - (v / yMax) * (box.y1 - box.y0);
    node.appendChild(svg('line', { x1: box.x0, x2: box.x1, y1: y, y2: y, class: 'gridline' }));
    node.appendChild(svg('text', { x: box.x0 - 6, y: y + 4, 'text-anchor': 'end', class: 'tick' }, fmt(v, step < 1 ? 2 : 0)));
  }
  node.appendChild(svg('line', { x1: box.x0, x2: box.x0, y1: box.y0, y2: box.y1, class: 'axis' }));
  node.appendChild(svg('line', { x1: box.x0, x2: box.x1, y1: box.y1, y2: box.y1, class: 'axis' }));
  node.appendChild(svg('text', { x: 14, y: (box.y0 + box.y1) / 2, transform: `rotate(-90 14 ${(box.y0 + box.y1) / 2})`, 'text-anchor': 'middle', class: 'axis-label' }, yLabel));
  if (xLabel) node.appendChild(svg('text', { x: (box.x0 + box.x1) / 2, y: H - 6, 'text-anchor': 'middle', class: 'axis-label' }, xLabel));
  return box;
}

function percentile(sorted, p) {
  if (sorted.length === 0) return NaN;
  const i = Math.min(sorted.length - 1, Math.max(0, Math.ceil(p * sorted.length) - 1));
  return sorted[i];
}

function renderResponse() {
  const node = $('response-chart');
  clear(node);
  const samples = hmi.snap.response_ms || [];
  const byRobot = new Map();
  for (const [addr, ms] of samples) {
    if (typeof ms !== 'number' || !isFinite(ms)) continue;
    if (!byRobot.has(addr)) byRobot.set(addr, []);
    byRobot.get(addr).push(ms);
  }
  const W = 640, H = 260;
  const stats = $('response-stats');
  clear(stats);
  if (byRobot.size === 0) {
    node.setAttribute('viewBox', `0 0 ${W} ${H}`);
    node.appendChild(svg('text', { x: W / 2, y: H / 2, 'text-anchor': 'middle', class: 'empty' }, 'no commands answered yet'));
    return;
  }
  let yMax = 0, n = 0;
  for (const v of byRobot.values()) { n = Math.max(n, v.length); for (const x of v) yMax = Math.max(yMax, x); }
  yMax = yMax > 0 ? yMax * 1.1 : 1;
  const box = axes(node, W, H, yMax, 'response time (ms)', 'command');
  const sx = (i) => box.x0 + (n <= 1 ? 0.5 : i / (n - 1)) * (box.x1 - box.x0);
  const sy = (v) => box.y1 - (v / yMax) * (box.y1 - box.y0);
  const step = niceStep(Math.max(n - 1, 1), 6);
  for (let i = 0; i < n; i += step) {
    node.appendChild(svg('text', { x: sx(i), y: box.y1 + 16, 'text-anchor': 'middle', class: 'tick' }, i + 1));
  }
  for (const [addr, values] of [...byRobot.entries()].sort((a, b) => a[0] - b[0])) {
    const colour = ROBOT_COLOURS[addr] || '#555';
    const d = values.map((v, i) => `${i === 0 ? 'M' : 'L'}${sx(i).toFixed(1)},${sy(v).toFixed(1)}`).join(' ');
    node.appendChild(svg('path', { d, class: 'series', stroke: colour, 'data-robot': addr }));
    if (values.length <= 200) {
      values.forEach((v, i) => node.appendChild(svg('circle', { cx: sx(i), cy: sy(v), r: 2, fill: colour })));
    }
    const sorted = [...values].sort((a, b) => a - b);
    const mean = values.reduce((a, b) => a + b, 0) / values.length;
    const item = el('span', { class: 'stat', 'data-robot': addr });
    const sw = el('span', { class: 'swatch' });
    sw.style.background = colour;
    item.appendChild(sw);
    item.appendChild(document.createTextNode(
      `robot ${addr}: ${values.length} commands, mean ${mean.toFixed(2)} ms, p99 ${percentile(sorted, 0.99).toFixed(2)} ms, max ${sorted[sorted.length - 1].toFixed(2)} ms`));
    stats.appendChild(item);
  }
}

function drawResiduals(node, W, H, cal, res) {
  let yMax = 0;
  for (const p of res) yMax = Math.max(yMax, p.error_mm || 0);
  if (typeof cal.rms_mm === 'number') yMax = Math.max(yMax, cal.rms_mm);
  yMax = yMax > 0 ? yMax * 1.15 : 0.1;
  const box = axes(node, W, H, yMax, 'residual (mm)', null, 96);
  const slot = (box.x1 - box.x0) / Math.max(res.length, 1);
  res.forEach((p, i) => {
    const v = p.error_mm || 0;
    const x = box.x0 + i * slot + slot * 0.15;
    const y = box.y1 - (v / yMax) * (box.y1 - box.y0);
    const bar = svg('rect', { x, y, width: slot * 0.7, height: box.y1 - y, class: 'bar' + (p.outlier ? ' outlier' : ''), 'data-point': p.name });
    bar.appendChild(svg('title', {}, `${p.name}: ${fmt(v, 4)} mm (dx ${fmt(p.dx_mm, 4)}, dy ${fmt(p.dy_mm, 4)}, dz ${fmt(p.dz_mm, 4)})${p.outlier ? ', outlier' : ''}`));
    node.appendChild(bar);
    if (res.length <= 30) {
      const cx = x + slot * 0.35;
      node.appendChild(svg('text', { x: cx, y: box.y1 + 14, 'text-anchor': 'end', transform: `rotate(-35 ${cx} ${box.y1 + 14})`, class: 'tick' }, p.name));
    }
  });
  if (typeof cal.rms_mm === 'number') {
    const y = box.y1 - (cal.rms_mm / yMax) * (box.y1 - box.y0);
    node.appendChild(svg('line', { x1: box.x0, x2: box.x1, y1: y, y2: y, class: 'rms-line' }));
    node.appendChild(svg('text', { x: box.x1 + 6, y: y - 3, class: 'rms-label' }, 'RMS'));
    node.appendChild(svg('text', { x: box.x1 + 6, y: y + 12, class: 'rms-label' }, `${fmt(cal.rms_mm, 4)} mm`));
  }
}

function renderCalibration() {
  const node = $('calibration-chart');
  clear(node);
  const dl = $('calibration-numbers');
  clear(dl);
  const warnings = $('calibration-warnings');
  clear(warnings);
  const cal = hmi.snap.calibration;
  const W = 640, H = 260;
  node.setAttribute('viewBox', `0 0 ${W} ${H}`);
  if (!cal || typeof cal !== 'object') {
    node.appendChild(svg('text', { x: W / 2, y: H / 2, 'text-anchor': 'middle', class: 'empty' }, 'no calibration report'));
    return;
  }
  // The full `calib pair` report has a residual per point; a calibration
  // file's summary has only the figures.
  const res = Array.isArray(cal.residuals) ? cal.residuals : [];
  if (res.length === 0) {
    node.appendChild(svg('text', { x: W / 2, y: H / 2, 'text-anchor': 'middle', class: 'empty' },
      'this report has no per-point residuals'));
  } else {
    drawResiduals(node, W, H, cal, res);
  }
  const pe = cal.predicted_error_mm || {};
  const sig = cal.point_sigma_mm || {};
  const mm = (v) => (typeof v === 'number' ? `${fmt(v, 4)} mm` : null);
  const rows = [
    ['common points', res.length || cal.points],
    ['RMS', mm(cal.rms_mm)],
    ['max', mm(cal.max_mm)],
    ['predicted error at the points\u2019 centroid', mm(pe.centroid)],
    ['predicted error, worst workspace corner', mm(pe.workspace_worst)],
    ['point noise used', mm(sig.used)],
  ];
  if (Array.isArray(cal.outliers) && cal.outliers.length) rows.push(['outliers', cal.outliers.join(', ')]);
  for (const [k, v] of rows) {
    if (v === null || v === undefined) continue;
    dl.appendChild(el('dt', {}, k));
    dl.appendChild(el('dd', { 'data-key': k }, v));
  }
  for (const w of cal.warnings || []) warnings.appendChild(el('li', {}, w));
}

// ---------------------------------------------------------------- journal

function scheduleHole() {
  if (hmi.holeTimer) return;
  hmi.holeTimer = setTimeout(() => { hmi.holeTimer = null; loadHole(); }, 400);
}

function scheduleJournal() {
  if (hmi.journalTimer !== null) return;
  hmi.journalTimer = setTimeout(() => { hmi.journalTimer = null; loadJournal(); }, 400);
}

async function loadJournal() {
  try {
    const res = await fetch('/api/journal', { credentials: 'same-origin' });
    const body = await res.json();
    if (res.ok && Array.isArray(body)) {
      hmi.journalRows = body;
      hmi.journalError = '';
    } else {
      hmi.journalRows = [];
      hmi.journalError = body.error || `HTTP ${res.status}`;
    }
  } catch (e) {
    hmi.journalError = 'journal unavailable: ' + e;
  }
  renderJournal();
}

// The server sends each hole's columns in table order (the CSV header's):
// the page takes the columns and their order from the first row.
const JOURNAL_DIGITS = {
  normal_x: 4, normal_y: 4, normal_z: 4, normal_deviation_deg: 3,
  truth_position_mm: 3, truth_normal_deg: 3, truth_slave_position_mm: 3,
  truth_slave_normal_deg: 3, truth_coaxiality_mm: 3, truth_coaxiality_deg: 3,
};

function renderJournal() {
  const table = $('journal-table');
  const head = table.tHead;
  const body = table.tBodies[0];
  clear(head); clear(body);
  const rows = hmi.journalRows;
  if (rows.length === 0) {
    $('journal-status').textContent = hmi.journalError || 'no holes in the journal';
    return;
  }
  const cols = Object.keys(rows[0]);
  const tr = el('tr');
  for (const c of cols) tr.appendChild(el('th', {}, c));
  head.appendChild(tr);
  const filter = $('journal-filter').value.trim().toLowerCase();
  let shown = 0;
  for (const r of rows) {
    const cells = cols.map((c) => fmt(r[c], JOURNAL_DIGITS[c] === undefined ? 2 : JOURNAL_DIGITS[c]));
    if (filter && !cells.some((t) => t.toLowerCase().includes(filter))) continue;
    const row = el('tr', { 'data-id': r.id, class: 'state-' + r.state });
    cells.forEach((t, i) => row.appendChild(el('td', { class: typeof r[cols[i]] === 'number' ? 'num' : '' }, t)));
    body.appendChild(row);
    shown++;
  }
  $('journal-status').textContent = filter ? `${shown} of ${rows.length} holes` : `${rows.length} holes`;
}

// ---------------------------------------------------------------- one hole

// Opens the details of hole `id`: its journal row and its step history,
// from GET /api/hole/{id} (read again while it stays open and the hole changes).
async function showHole(id) {
  if (hmi.holeShown !== id) {
    hmi.holeRecord = null;
    $('disposition-result').textContent = '';
    renderDisposition();
  }
  hmi.holeShown = id;
  $('view-hole').hidden = false;
  $('hole-title').textContent = id;
  await loadHole();
}

async function loadHole() {
  const id = hmi.holeShown;
  if (!id) return;
  const status = $('hole-status');
  let body;
  try {
    const res = await fetch('/api/hole/' + encodeURIComponent(id), { credentials: 'same-origin' });
    body = await res.json();
    if (!res.ok) {
      status.textContent = body.error || `HTTP ${res.status}`;
      hmi.holeRecord = null;
      renderDisposition();
      clear($('hole-record'));
      clear($('hole-steps').tBodies[0]);
      return;
    }
  } catch (e) {
    status.textContent = 'journal unavailable: ' + e;
    return;
  }
  if (hmi.holeShown !== id) return;
  hmi.holeRecord = body.hole;
  renderDisposition();
  status.textContent = `${body.steps.length} step records`;
  const dl = $('hole-record');
  clear(dl);
  for (const [k, v] of Object.entries(body.hole || {})) {
    if (v === null || v === undefined || v === '') continue;
    dl.appendChild(el('dt', {}, k));
    dl.appendChild(el('dd', { 'data-key': k }, fmt(v, JOURNAL_DIGITS[k] === undefined ? 3 : JOURNAL_DIGITS[k])));
  }
  const tbody = $('hole-steps').tBodies[0];
  clear(tbody);
  for (const st of body.steps) {
    const tr = el('tr', { class: 'phase-' + st.phase, 'data-step': st.step });
    tr.appendChild(el('td', { class: 'num' }, st.seq));
    tr.appendChild(el('td', {}, st.step));
    tr.appendChild(el('td', {}, st.phase));
    tr.appendChild(el('td', {}, st.at));
    tr.appendChild(el('td', { class: 'status-text' }, detailText(st.detail)));
    tr.appendChild(el('td', { class: 'truth' }, truthText(st.detail)));
    tbody.appendChild(tr);
  }
  const scored = [...new Set(body.steps.filter((st) => truthText(st.detail)).map((st) => st.step))];
  $('hole-truth').textContent = scored.length
    ? `scored against the twin's truth at: ${scored.join(', ')} (the tools clamped while the master drilled)`
    : 'no step scored against a truth (only the twin knows it)';
}

// The twin's truth a step was scored against (journaled with the drill
// step): each tool's position and axis error and the tools' coaxiality.
const TRUTH = [
  ['truth_position_mm', 'master', ' mm'], ['truth_normal_deg', 'axis', '°'],
  ['truth_slave_position_mm', 'slave', ' mm'], ['truth_slave_normal_deg', 'axis', '°'],
  ['truth_coaxiality_mm', 'coaxiality', ' mm'], ['truth_coaxiality_deg', 'axes apart', '°'],
];

function truthText(d) {
  if (!d || typeof d !== 'object') return '';
  return TRUTH.filter(([k]) => typeof d[k] === 'number')
    .map(([k, name, unit]) => `${name} ${fmt(d[k], 3)}${unit}`)
    .join(' · ');
}

// The inspection's disposition of the hole shown, when it needs
// inspection: Accept, Redo or Scrap with a reason, enabled for an operator.
function renderDisposition() {
  const h = hmi.holeRecord;
  const box = $('hole-disposition');
  box.hidden = !h || h.state !== 'needs_inspection';
  if (box.hidden) return;
  const operator = hmi.me && hmi.me.role === 'operator';
  for (const b of box.querySelectorAll('button[data-disposition]')) {
    b.disabled = !operator;
    b.title = operator ? '' : 'log in as an operator to dispose of the hole';
  }
  $('disposition-reason').disabled = !operator;
}

async function dispose(disposition) {
  const id = hmi.holeShown;
  const out = $('disposition-result');
  if (!id) return;
  try {
    const reason = $('disposition-reason').value;
    const r = await postJson('/api/hole/' + encodeURIComponent(id) + '/disposition', { disposition, reason });
    out.textContent = r.ok ? `hole ${id}: ${disposition}, now ${r.data.state}` : (r.data.error || `HTTP ${r.status}`);
    out.className = r.ok ? 'ok' : 'refused';
    if (r.ok) $('disposition-reason').value = '';
  } catch (e) {
    out.textContent = `not sent: ${e}`;
    out.className = 'refused';
  }
  loadHole();
  loadAudit();
}

// A step's detail (measurements, the begin detail or the failure's reason)
// as "key value" pairs, nulls left out.
function detailText(d) {
  if (d === null || d === undefined) return '';
  if (typeof d !== 'object') return String(d);
  return Object.entries(d)
    .filter(([k, v]) => v !== null && v !== undefined && !k.startsWith('truth_'))
    .map(([k, v]) => `${k} ${typeof v === 'object' ? JSON.stringify(v) : fmt(v, 4)}`)
    .join(' · ');
}

// ---------------------------------------------------------------- alarms

function renderAlarms() {
  const alarms = (hmi.snap && hmi.snap.alarms) || [];
  const body = $('alarm-table').tBodies[0];
  clear(body);
  const operator = hmi.me && hmi.me.role === 'operator';
  const active = alarms.filter((a) => a.state === 'active').length;
  $('alarm-count').textContent = alarms.length ? `${active} active of ${alarms.length}, newest first` : 'none';
  for (const a of [...alarms].reverse()) {
    const tr = el('tr', { 'data-id': a.id, class: 'alarm-' + a.state });
    tr.appendChild(el('td', {}, timeText(a.at_us)));
    tr.appendChild(el('td', {}, a.hole ? `${a.source}, hole ${a.hole}` : a.source));
    tr.appendChild(el('td', { class: 'status-text alarm-text' }, a.text));
    tr.appendChild(el('td', {}, alarmStateText(a)));
    const td = el('td');
    if (a.state === 'active') {
      const b = el('button', { type: 'button', class: 'ack', 'data-id': a.id }, 'Acknowledge');
      b.disabled = !operator;
      b.title = operator ? '' : 'log in as an operator to acknowledge';
      b.addEventListener('click', () => alarmAction('ack', a.id, 'acknowledged'));
      td.appendChild(b);
    }
    if (a.state !== 'reset') {
      // The reset rule (control::Alarm::resettable): its cause has cleared,
      // or an alarm without a lasting cause has been acknowledged.
      const ready = a.cause ? a.cleared_at_us != null : a.state === 'acknowledged';
      const b = el('button', { type: 'button', class: 'reset', 'data-id': a.id }, 'Reset');
      b.disabled = !operator || !ready;
      b.title = !operator ? 'log in as an operator to reset'
        : ready ? '' : (a.cause ? 'its cause is still present' : 'acknowledge it first');
      b.addEventListener('click', () => alarmAction('reset', a.id, 'reset'));
      td.appendChild(b);
    }
    tr.appendChild(td);
    body.appendChild(tr);
  }
}

// An alarm's state in words, with its cause's when it has one.
function alarmStateText(a) {
  let text = a.state === 'active' ? 'active'
    : a.state === 'reset' ? `reset by ${a.reset_by} at ${timeText(a.reset_at_us)}`
      : `acknowledged by ${a.acknowledged_by} at ${timeText(a.acknowledged_at_us)}`;
  if (a.cause) text += a.cleared_at_us != null ? ` · cleared ${timeText(a.cleared_at_us)}` : ' · cause present';
  return text;
}

// Acknowledge or reset an alarm (`/api/alarm/ack`, `/api/alarm/reset`).
async function alarmAction(what, id, done) {
  const out = $('alarm-result');
  try {
    const r = await postJson(`/api/alarm/${what}`, { id });
    out.textContent = r.ok ? `alarm ${id} ${done}` : (r.data.error || `HTTP ${r.status}`);
    out.className = r.ok ? 'ok' : 'refused';
  } catch (e) {
    out.textContent = `not sent: ${e}`;
    out.className = 'refused';
  }
  loadAudit();
}

// ---------------------------------------------------------------- audit

async function loadAudit() {
  try {
    const res = await fetch('/api/audit', { credentials: 'same-origin' });
    if (!res.ok) return;
    renderAudit(await res.json());
  } catch (e) {
    // The live feed shows the link state; the next refresh retries.
  }
}

function renderAudit(entries) {
  const body = $('audit-table').tBodies[0];
  clear(body);
  for (const a of [...entries].reverse()) {
    const tr = el('tr', { class: a.accepted ? 'accepted' : 'refused' });
    tr.appendChild(el('td', {}, timeText(a.at_us)));
    tr.appendChild(el('td', {}, a.channel));
    tr.appendChild(el('td', {}, a.user || '(anonymous)'));
    tr.appendChild(el('td', {}, a.role));
    tr.appendChild(el('td', {}, a.command));
    tr.appendChild(el('td', {}, a.accepted ? 'accepted' : 'refused'));
    tr.appendChild(el('td', {}, a.outcome));
    body.appendChild(tr);
  }
}

// ---------------------------------------------------------------- session and commands

async function postJson(path, body) {
  const res = await fetch(path, {
    method: 'POST',
    credentials: 'same-origin',
    headers: { 'Content-Type': 'application/json' },
    body: JSON.stringify(body),
  });
  let data = {};
  try { data = await res.json(); } catch (e) { data = { error: `HTTP ${res.status}` }; }
  return { ok: res.ok, status: res.status, data };
}

async function loadMe() {
  try {
    const res = await fetch('/api/me', { credentials: 'same-origin' });
    setMe(res.ok ? await res.json() : null);
  } catch (e) {
    setMe(null);
  }
}

function setMe(me) {
  hmi.me = me;
  $('login-form').hidden = !!me;
  $('who-box').hidden = !me;
  $('who').textContent = me ? `${me.user} · ${me.role}` : '';
  renderButtons();
  if (hmi.snap) { renderAlarms(); renderJob(hmi.snap); }
  renderDisposition();
}

async function login(ev) {
  ev.preventDefault();
  const err = $('login-error');
  err.textContent = '';
  const user = $('login-user').value;
  const password = $('login-password').value;
  const button = $('login-button');
  button.disabled = true;
  try {
    const r = await postJson('/api/login', { user, password });
    if (r.ok) {
      $('login-password').value = '';
      setMe(r.data);
    } else {
      err.textContent = r.data.error || `login failed (HTTP ${r.status})`;
    }
  } catch (e) {
    err.textContent = 'login failed: ' + e;
  } finally {
    button.disabled = false;
  }
}

async function logout() {
  try { await postJson('/api/logout', {}); } catch (e) { /* the session ends server-side anyway */ }
  setMe(null);
  $('command-result').textContent = '';
}

async function sendCommand(cmd) {
  const out = $('command-result');
  out.textContent = `${cmd}…`;
  out.className = '';
  try {
    const r = await postJson('/api/command', { command: cmd });
    if (r.ok) {
      out.textContent = `${cmd} accepted: the cell is ${r.data.state}`;
      out.className = 'ok';
    } else {
      out.textContent = r.data.error || `${cmd} refused (HTTP ${r.status})`;
      out.className = 'refused';
      if (r.status === 401) setMe(null);
    }
  } catch (e) {
    out.textContent = `${cmd} not sent: ${e}`;
    out.className = 'refused';
  }
  loadAudit();
}

function init() {
  $('login-form').addEventListener('submit', login);
  $('logout-button').addEventListener('click', logout);
  for (const b of document.querySelectorAll('button.cmd')) {
    b.addEventListener('click', () => sendCommand(b.dataset.command));
  }
  $('journal-filter').addEventListener('input', renderJournal);
  $('journal-refresh').addEventListener('click', loadJournal);
  $('job-form').addEventListener('submit', loadJob);
  buildLegend();
  loadMe();
  loadJournal();
  loadAudit();
  // Commands from other channels (OPC UA, the console) are not in the feed.
  setInterval(loadAudit, 5000);
  window.addEventListener('resize', () => { if (hmi.snap) renderCell(); });
  initMapControls();
  $('hole-close').addEventListener('click', () => { hmi.holeShown = null; $('view-hole').hidden = true; });
  for (const b of document.querySelectorAll('#hole-disposition button[data-disposition]')) {
    b.addEventListener('click', () => dispose(b.dataset.disposition));
  }
  connect();
}

document.addEventListener('DOMContentLoaded', init);
