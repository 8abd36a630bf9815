"""One self-contained HTML page of a batch's (or validate's) records.

``write_html(path, records, summary)`` writes a page that opens offline: its CSS and script are
inline, its chart is inline SVG, it names no font, script or style outside itself, and its
Content-Security-Policy lets it load nothing but its own images (files beside it, by relative
address). It has counts by status and by code, a bar chart of the findings, and a table of the
assets that can be filtered (text, status, code, verify verdict) and sorted by any column, with
keyboard-usable controls, headings, captions and alt text. Each asset may carry thumbnails (its
preview, its --verify heat map, its normal map; ``assets``, see batch/previews.py): they are
``loading="lazy"`` images with their sizes given, so a page of 1,000 assets fetches only what
is on screen.

The page depends only on its inputs (records sorted by path, no clock, no machine name): the
same records give the same bytes.

Records are batch's NDJSON records (docs/batch.md): ``path``, ``status``, ``error`` ({"code",
"message"} or None), ``output`` and, with --validate, ``validation`` ({"errors", "warnings",
"findings": [{"code", "severity", "message", "location"}]}). A validate report becomes such
records through ``validate_records``.
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from urllib.parse import quote

STATUS_ORDER = ("failed", "ok", "skipped", "orphaned", "pruned", "unpaired")
SEVERITY_ORDER = {"failure": 0, "error": 1, "warning": 2, "info": 3}
THUMBNAIL_CSS_PX = 96
ROLES = (("preview", "Preview"), ("heat", "Verify heat map"), ("normal", "Normal map"))


def _e(value) -> str:
    return html.escape("" if value is None else str(value), quote=True)


def _codes_of(record: dict) -> list[tuple[str, str]]:
    """[(code, severity)] of one record: its failure code ("failure") and its findings' codes."""
    codes = []
    error = record.get("error")
    if isinstance(error, dict) and error.get("code"):
        codes.append((str(error["code"]), "failure"))
    validation = record.get("validation") or {}
    for finding in validation.get("findings") or []:
        if finding.get("severity") in ("error", "warning"):
            codes.append((str(finding.get("code")), finding["severity"]))
    return codes


def tally(records: list) -> dict:
    """{"status": {status: assets}, "codes": [{"code", "severity", "assets", "occurrences"}]}: the
    counts the page shows (codes by severity, then by assets, then by name)."""
    status: dict = {}
    codes: dict = {}
    for record in records:
        status[record.get("status")] = status.get(record.get("status"), 0) + 1
        seen = set()
        for code, severity in _codes_of(record):
            entry = codes.setdefault((code, severity), {"code": code, "severity": severity, "assets": 0, "occurrences": 0})
            entry["occurrences"] += 1
            if (code, severity) not in seen:
                entry["assets"] += 1
                seen.add((code, severity))
    order = {name: k for k, name in enumerate(STATUS_ORDER)}
    return {
        "status": dict(sorted(status.items(), key=lambda item: (order.get(item[0], len(order)), str(item[0])))),
        "codes": sorted(codes.values(), key=lambda c: (SEVERITY_ORDER.get(c["severity"], 9), -c["assets"], c["code"])),
    }


def validate_records(report: dict) -> tuple[list, dict]:
    """(records, summary) of a validate report (``ValidateReport.as_dict()``, schema
    tangentbake.validate/1) in the shape write_html reads: one record per file, ``failed`` when
    it has errors or could not be read (its first input error as the failure), ``ok`` otherwise."""
    records = []
    for file in report.get("files", []):
        findings = [f for f in file.get("findings", []) if f.get("severity") != "info"]
        counts = file.get("counts", {})
        problems = file.get("input_errors") or []
        errors = int(counts.get("error", 0)) + len(problems)
        records.append(
            {
                "type": "file",
                "path": file.get("path"),
                "status": "failed" if errors else "ok",
                "output": None,
                "error": {"code": "input", "message": problems[0]} if problems else None,
                "validation": {
                    "errors": errors,
                    "warnings": int(counts.get("warning", 0)),
                    "infos": int(counts.get("info", 0)),
                    "findings": findings,
                },
            }
        )
    summary = dict(report.get("summary", {}))
    summary["type"] = "summary"
    return records, summary


# ---------------------------------------------------------------------------------------- page

_CSS = """
:root{--fg:#1b1b1b;--muted:#555;--bg:#fff;--line:#d6d6d6;--head:#f3f3f3;--focus:#0b57d0;
--failed:#b3261e;--ok:#146c2e;--skipped:#555;--warning:#8a5300;--error:#b3261e;--failure:#6b1f7a}
*{box-sizing:border-box}
body{margin:0;font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,"Helvetica Neue",Arial,sans-serif;color:var(--fg);background:var(--bg)}
header,main{max-width:1280px;margin:0 auto;padding:0 16px}
header{padding-top:12px}
h1{font-size:1.6rem;margin:.4em 0 .2em}h2{font-size:1.25rem;margin:1.4em 0 .5em}h3{font-size:1.05rem;margin:1em 0 .4em}
.skip{position:absolute;left:-9999px;top:0;background:#fff;padding:6px 10px;border:2px solid var(--focus)}
.skip:focus{left:8px;top:8px;z-index:10}
:focus-visible{outline:3px solid var(--focus);outline-offset:2px}
.cards{display:flex;flex-wrap:wrap;gap:10px;margin:0;padding:0;list-style:none}
.cards li{border:1px solid var(--line);border-radius:6px;padding:8px 14px;min-width:110px}
.cards .n{display:block;font-size:1.5rem;font-weight:600}
.s-failed{color:var(--failed)}.s-ok{color:var(--ok)}.s-skipped{color:var(--skipped)}
.sev-error,.sev-failure{color:var(--error)}.sev-warning{color:var(--warning)}
table{border-collapse:collapse}
th,td{border-bottom:1px solid var(--line);padding:6px 8px;text-align:left;vertical-align:top}
thead th{background:var(--head);position:sticky;top:0;z-index:1}
td.num,th.num{text-align:right;font-variant-numeric:tabular-nums}
.counts{display:flex;flex-wrap:wrap;gap:32px}
#filters{display:flex;flex-wrap:wrap;gap:12px;align-items:flex-end;margin:8px 0}
#filters label{display:flex;flex-direction:column;font-size:.9rem;color:var(--muted)}
#filters input,#filters select,#filters button{font:inherit;padding:4px 6px;min-height:32px}
th button{font:inherit;font-weight:600;background:none;border:0;padding:0;cursor:pointer;color:inherit;text-align:inherit}
th button::after{content:"";display:inline-block;width:1em}
th[aria-sort=ascending] button::after{content:"\\2191"}th[aria-sort=descending] button::after{content:"\\2193"}
#asset-table{width:100%;table-layout:fixed;min-width:1100px}
#asset-table col.c-path{width:21%}#asset-table col.c-status{width:7%}#asset-table col.c-codes{width:19%}
#asset-table col.c-n{width:8%}#asset-table col.c-p99{width:8%}#asset-table col.c-img{width:112px}
#asset-table tbody tr{content-visibility:auto;contain-intrinsic-size:auto 112px}
#asset-table th[scope=row]{font-weight:400;word-break:break-all;max-width:340px}
.path{font-family:ui-monospace,SFMono-Regular,Menlo,Consolas,monospace;font-size:.9rem}
.badge{font-weight:600}
img.thumb{width:96px;height:auto;background:#000;display:block}
.none{color:var(--muted);font-size:.85rem}
details{margin-top:4px;font-size:.88rem}
details ul{margin:4px 0;padding-left:18px}
.msg{word-break:break-word}
figure{margin:0}
svg text{font:12px system-ui,-apple-system,"Segoe UI",Roboto,Arial,sans-serif;fill:var(--fg)}
.ramp{display:block;max-width:420px;width:100%;height:auto}
@media (prefers-color-scheme:dark){:root{--fg:#e8e8e8;--muted:#aaa;--bg:#161616;--line:#3a3a3a;--head:#222;
--failed:#ff8a80;--ok:#7bd88f;--skipped:#bbb;--warning:#ffcc66;--error:#ff8a80;--failure:#e1a6f0;--focus:#8ab4f8}
.skip{background:#161616}}
"""

_SCRIPT = """
(function () {
  "use strict";
  var table = document.getElementById("asset-table");
  var body = table.tBodies[0];
  var rows = Array.prototype.slice.call(body.rows);
  var search = document.getElementById("f-text");
  var status = document.getElementById("f-status");
  var code = document.getElementById("f-code");
  var verify = document.getElementById("f-verify");
  var shown = document.getElementById("shown");
  function apply() {
    var q = search.value.trim().toLowerCase(), s = status.value, c = code.value, v = verify.value, n = 0;
    for (var i = 0; i < rows.length; i++) {
      var d = rows[i].dataset;
      var keep = (!q || d.text.indexOf(q) >= 0) && (!s || d.status === s) &&
        (!c || (" " + d.codes + " ").indexOf(" " + c + " ") >= 0) && (!v || d.verify === v);
      rows[i].hidden = !keep;
      if (keep) { n++; }
    }
    shown.textContent = "Showing " + n + " of " + rows.length + " assets";
    table.setAttribute("data-shown", String(n));
  }
  var heads = Array.prototype.slice.call(table.tHead.rows[0].cells);
  function sortBy(key, numeric, direction) {
    var sign = direction === "descending" ? -1 : 1;
    rows.sort(function (a, b) {
      var x = a.dataset[key], y = b.dataset[key], r;
      if (numeric) {
        x = x === "" ? -Infinity : parseFloat(x);
        y = y === "" ? -Infinity : parseFloat(y);
        r = x < y ? -1 : (x > y ? 1 : 0);
      } else {
        r = x < y ? -1 : (x > y ? 1 : 0);
      }
      if (r === 0) { r = a.dataset.path < b.dataset.path ? -1 : (a.dataset.path > b.dataset.path ? 1 : 0); return r; }
      return sign * r;
    });
    var fragment = document.createDocumentFragment();
    for (var i = 0; i < rows.length; i++) { fragment.appendChild(rows[i]); }
    body.appendChild(fragment);
    heads.forEach(function (th) {
      var button = th.querySelector("button");
      if (!button) { return; }
      if (button.dataset.key === key) { th.setAttribute("aria-sort", direction); } else { th.removeAttribute("aria-sort"); }
    });
  }
  heads.forEach(function (th) {
    var button = th.querySelector("button");
    if (!button) { return; }
    button.addEventListener("click", function () {
      var next = th.getAttribute("aria-sort") === "ascending" ? "descending" : "ascending";
      sortBy(button.dataset.key, button.dataset.type === "num", next);
    });
  });
  [search, status, code, verify].forEach(function (control) {
    control.addEventListener("input", apply);
    control.addEventListener("change", apply);
  });
  document.getElementById("filters").addEventListener("submit", function (event) { event.preventDefault(); apply(); });
  document.getElementById("f-reset").addEventListener("click", function () {
    search.value = ""; status.value = ""; code.value = ""; verify.value = ""; apply();
  });
  apply();
  document.documentElement.setAttribute("data-ready", "1");
}());
"""

_CSP = (
    "default-src 'none'; img-src 'self' file:; style-src 'unsafe-inline'; script-src 'unsafe-inline'; "
    "base-uri 'none'; form-action 'none'"
)
_RAMP = (("0", "#000099"), ("25", "#00cc00"), ("50", "#ffff00"), ("100", "#ff0000"))  # heat_map's stops
SEVERITY_COLOURS = {"failure": "#6b1f7a", "error": "#b3261e", "warning": "#b26a00"}


def _verify_of(entry: dict | None) -> str:
    verify = (entry or {}).get("verify")
    if not verify:
        return "none"
    return "passed" if verify.get("passed") else "failed"


def _chart(codes: list) -> str:
    """Inline SVG: one horizontal bar per code (assets with it), coloured by severity."""
    if not codes:
        return '<p id="chart-none">No findings: no asset failed, and no error or warning was found.</p>'
    label_w, bar_w, row_h, top = 260, 420, 26, 28
    most = max(c["assets"] for c in codes)
    height = top + row_h * len(codes) + 10
    width = label_w + bar_w + 60
    parts = [
        f'<svg id="chart" role="img" aria-labelledby="chart-title chart-desc" viewBox="0 0 {width} {height}" '
        f'width="{width}" height="{height}" xmlns="http://www.w3.org/2000/svg">',
        '<title id="chart-title">Assets by code</title>',
        f'<desc id="chart-desc">{len(codes)} codes; the longest bar is {most} assets. The table "By code" holds the same numbers.</desc>',
    ]
    x = 0
    for severity in ("failure", "error", "warning"):
        if any(c["severity"] == severity for c in codes):
            parts.append(f'<rect x="{x}" y="4" width="12" height="12" fill="{SEVERITY_COLOURS[severity]}"/>')
            parts.append(f'<text x="{x + 16}" y="15">{_e(severity)}</text>')
            x += 110
    for k, c in enumerate(codes):
        y = top + k * row_h
        w = max(2, round(bar_w * c["assets"] / most))
        parts.append(
            f'<g class="bar" data-code="{_e(c["code"])}"><title>{_e(c["code"])} ({_e(c["severity"])}): {c["assets"]} assets, {c["occurrences"]} occurrences</title>'
        )
        parts.append(f'<text x="{label_w - 8}" y="{y + 16}" text-anchor="end">{_e(c["code"])}</text>')
        parts.append(
            f'<rect x="{label_w}" y="{y + 3}" width="{w}" height="{row_h - 8}" fill="{SEVERITY_COLOURS.get(c["severity"], "#555")}"/>'
        )
        parts.append(f'<text x="{label_w + w + 6}" y="{y + 16}">{c["assets"]}</text></g>')
    parts.append("</svg>")
    return "".join(parts)


def _thumb(entry: dict | None, role: str, title: str, path: str) -> str:
    src = (entry or {}).get(role)
    if not src:
        return '<td><span class="none">none</span></td>'
    size = ((entry or {}).get("sizes") or {}).get(role) or [THUMBNAIL_CSS_PX, THUMBNAIL_CSS_PX]
    alt = f"{title} of {path}"
    if role == "heat" and entry.get("verify"):
        v = entry["verify"]
        alt += f": verify {'passed' if v.get('passed') else 'failed'}, p99 {v.get('p99')} degrees"
    url = quote(src)
    return (
        f'<td><a href="{_e(url)}"><img class="thumb" src="{_e(url)}" loading="lazy" decoding="async" '
        f'width="{int(size[0])}" height="{int(size[1])}" alt="{_e(alt)}"></a></td>'
    )


def _row(record: dict, entry: dict | None) -> str:
    path = record.get("path") or ""
    status = record.get("status") or ""
    codes = _codes_of(record)
    names = sorted({c for c, _ in codes})
    validation = record.get("validation") or {}
    errors = validation.get("errors", "")
    warnings = validation.get("warnings", "")
    verify = (entry or {}).get("verify") or {}
    p99 = verify.get("p99", "")
    error = record.get("error") or {}
    messages = []
    if error.get("message"):
        messages.append(
            f'<li class="sev-failure"><strong>{_e(error.get("code"))}</strong>: <span class="msg">{_e(error["message"])}</span></li>'
        )
    for finding in validation.get("findings") or []:
        if finding.get("severity") in ("error", "warning"):
            messages.append(
                f'<li class="sev-{_e(finding["severity"])}"><strong>{_e(finding.get("code"))}</strong> '
                f'({_e(finding["severity"])}): <span class="msg">{_e(finding.get("message"))}</span></li>'
            )
    if (entry or {}).get("error"):
        messages.append(f'<li>preview: <span class="msg">{_e(entry["error"])}</span></li>')
    for primitive in verify.get("primitives", []):
        if not primitive.get("passed"):
            messages.append(
                f'<li class="sev-error">verify failed on {_e(primitive.get("primitive"))} ({_e(primitive.get("judged"))}, '
                f"p99 {_e(primitive.get('p99'))}&#176;)</li>"
            )
    text = " ".join([path, status, *names, error.get("message") or "", record.get("output") or ""]).lower()
    details = (
        f"<details><summary>{len(messages)} note{'s' if len(messages) != 1 else ''}</summary><ul>{''.join(messages)}</ul></details>"
        if messages
        else ""
    )
    output = (
        f'<div class="none">&#8594; <span class="path">{_e(record["output"])}</span></div>'
        if record.get("output") and status in ("ok", "skipped")
        else ""
    )
    verdict = _verify_of(entry)
    p99_cell = f"{p99}&#176; {'passed' if verdict == 'passed' else 'failed'}" if p99 != "" else '<span class="none">none</span>'
    return (
        f'<tr data-path="{_e(path)}" data-status="{_e(status)}" data-codes="{_e(" ".join(names))}" data-code="{_e(names[0] if names else "")}" '
        f'data-errors="{_e(errors)}" data-warnings="{_e(warnings)}" data-p99="{_e(p99)}" data-verify="{verdict}" data-text="{_e(text)}">'
        f'<th scope="row"><span class="path">{_e(path)}</span>{output}{details}</th>'
        f'<td><span class="badge s-{_e(status)}">{_e(status)}</span></td>'
        f"<td>{'<br>'.join(_e(n) for n in names) or '<span class=none>none</span>'}</td>"
        f'<td class="num">{_e(errors)}</td><td class="num">{_e(warnings)}</td><td class="num">{p99_cell}</td>'
        + "".join(_thumb(entry, role, title, path) for role, title in ROLES)
        + "</tr>"
    )


def _options(values, label_of=lambda v: v) -> str:
    return "".join(f'<option value="{_e(v)}">{_e(label_of(v))}</option>' for v in values)


def render_html(
    records: list, summary: dict | None = None, assets: dict | None = None, title: str = "tangentbake batch report"
) -> str:
    """The page as a string (write_html writes it); see the module docstring."""
    assets = assets or {}
    summary = summary or {}
    files = sorted((r for r in records if r.get("type") in ("file", "pair", None)), key=lambda r: str(r.get("path")))
    counts = tally(files)
    has_thumbs = any(assets.get(r.get("path")) for r in files)
    status_cards = (
        "".join(f'<li><span class="n s-{_e(s)}">{n}</span>{_e(s)}</li>' for s, n in counts["status"].items())
        or "<li><span class=n>0</span>assets</li>"
    )
    status_rows = "".join(
        f'<tr><th scope="row" class="s-{_e(s)}">{_e(s)}</th><td class="num">{n}</td></tr>' for s, n in counts["status"].items()
    )
    code_rows = (
        "".join(
            f'<tr><th scope="row">{_e(c["code"])}</th><td class="sev-{_e(c["severity"])}">{_e(c["severity"])}</td>'
            f'<td class="num">{c["assets"]}</td><td class="num">{c["occurrences"]}</td></tr>'
            for c in counts["codes"]
        )
        or '<tr><td colspan="4">none</td></tr>'
    )
    facts = [f"{len(files)} assets"]
    for key, label in (("seconds", "s"),):
        if isinstance(summary.get(key), (int, float)):
            facts.append(f"{summary[key]:.2f} {label}")
    if "exit_code" in summary:
        facts.append(f"exit code {summary['exit_code']}")
    if summary.get("interrupted"):
        facts.append("interrupted: some files did not finish")
    verify_counts = {"passed": 0, "failed": 0}
    for r in files:
        verdict = _verify_of(assets.get(r.get("path")))
        if verdict in verify_counts:
            verify_counts[verdict] += 1
    if has_thumbs:
        facts.append(f"verify: {verify_counts['passed']} passed, {verify_counts['failed']} failed")
    codes_present = sorted({c["code"] for c in counts["codes"]})
    columns = [
        ("path", "text", "Asset"),
        ("status", "text", "Status"),
        ("code", "text", "Codes"),
        ("errors", "num", "Errors"),
        ("warnings", "num", "Warnings"),
        ("p99", "num", "Verify p99"),
    ]
    head = "".join(
        f'<th scope="col"{" class=num" if kind == "num" else ""}{" aria-sort=ascending" if key == "path" else ""}>'
        f'<button type="button" data-key="{key}" data-type="{kind}">{label}</button></th>'
        for key, kind, label in columns
    ) + "".join(f'<th scope="col">{title}</th>' for _, title in ROLES)
    body = "".join(_row(r, assets.get(r.get("path"))) for r in files)
    ramp = "".join(f'<stop offset="{o}%" stop-color="{c}"/>' for o, c in _RAMP)
    scale = (
        '<section aria-labelledby="scale-h"><h2 id="scale-h">Reading the heat maps</h2>'
        "<p>Each heat map is the <code>preview --verify</code> comparison of the asset's tangents with reference "
        "(mikktspace) tangents: every judged pixel's angle over its limit, black where nothing was judged. The scale under "
        "each heat map gives the degrees: row MAP for normal-mapped primitives (limit: the tolerance, 1&#176;), row PROBE "
        "for primitives without a normal map (limit: 10&#176;, validate's agreement rule).</p>"
        '<svg class="ramp" role="img" aria-labelledby="ramp-title" viewBox="0 0 420 44" width="420" height="44" xmlns="http://www.w3.org/2000/svg">'
        f'<title id="ramp-title">Colour ramp: blue at 0, green at half the limit, yellow at the limit, red at twice the limit and above</title>'
        f'<defs><linearGradient id="heat-ramp">{ramp}</linearGradient></defs>'
        '<rect x="10" y="4" width="400" height="16" fill="url(#heat-ramp)"/>'
        '<text x="10" y="38">0</text><text x="110" y="38" text-anchor="middle">&#189; limit</text>'
        '<text x="210" y="38" text-anchor="middle">limit</text><text x="410" y="38" text-anchor="end">2 &#215; limit</text></svg></section>'
    )
    return (
        "<!doctype html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">'
        '<meta name="referrer" content="no-referrer">'
        f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>"
        '<a class="skip" href="#assets">Skip to the assets</a>'
        f'<header><h1>{_e(title)}</h1><p id="facts">{_e("; ".join(facts))}</p></header><main>'
        '<section aria-labelledby="counts-h"><h2 id="counts-h">Counts</h2>'
        f'<ul class="cards" aria-label="Assets by status">{status_cards}</ul><div class="counts">'
        '<div><h3 id="by-status-h">By status</h3><table aria-labelledby="by-status-h"><thead><tr><th scope="col">status</th>'
        f'<th scope="col" class="num">assets</th></tr></thead><tbody>{status_rows}</tbody></table></div>'
        '<div><h3 id="by-code-h">By code</h3><table id="by-code" aria-labelledby="by-code-h"><thead><tr><th scope="col">code</th>'
        '<th scope="col">kind</th><th scope="col" class="num">assets</th><th scope="col" class="num">occurrences</th></tr></thead>'
        f"<tbody>{code_rows}</tbody></table></div></div></section>"
        '<section aria-labelledby="chart-h"><h2 id="chart-h">Findings</h2><figure>'
        f"{_chart(counts['codes'])}<figcaption>Assets per code: failures (why a file failed), errors and warnings "
        "of <code>--validate</code>.</figcaption></figure></section>"
        '<section id="assets" aria-labelledby="assets-h"><h2 id="assets-h">Assets</h2>'
        '<form id="filters" role="search" aria-label="Filter the assets">'
        '<label for="f-text">Path, code or message<input id="f-text" type="search" autocomplete="off"></label>'
        f'<label for="f-status">Status<select id="f-status"><option value="">any</option>{_options(counts["status"])}</select></label>'
        f'<label for="f-code">Code<select id="f-code"><option value="">any</option>{_options(codes_present)}</select></label>'
        '<label for="f-verify">Verify<select id="f-verify"><option value="">any</option>'
        '<option value="failed">failed</option><option value="passed">passed</option><option value="none">not rendered</option></select></label>'
        '<button type="button" id="f-reset">Show all</button></form>'
        f'<p id="shown" aria-live="polite">Showing {len(files)} of {len(files)} assets</p>'
        f'<table id="asset-table" data-shown="{len(files)}"><caption>Assets, sorted by path; the column buttons sort, the '
        "form above filters.</caption>"
        '<colgroup><col class="c-path"><col class="c-status"><col class="c-codes"><col class="c-n"><col class="c-n">'
        '<col class="c-p99"><col class="c-img"><col class="c-img"><col class="c-img"></colgroup>'
        f"<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></section>"
        f"{scale}</main><script>{_SCRIPT}</script></body></html>\n"
    )


def write_html(
    path, records: list, summary: dict | None = None, *, assets: dict | None = None, title: str = "tangentbake batch report"
) -> Path:
    """Write render_html's page to ``path`` atomically (a temporary file beside it, renamed);
    returns the path. ``assets``: {record path: {"preview", "heat", "normal": address relative
    to the page, "sizes": {role: [w, h]}, "verify": {"passed", "p99", ...}, "error"}}."""
    path = Path(path)
    data = render_html(records, summary, assets, title).encode("utf-8")
    from ..io.files import AtomicFiles

    with AtomicFiles(durable=False) as outputs:
        outputs.stage(path, lambda handle: handle.write(data))
        outputs.commit()
    return path


def records_from_ndjson(text: str) -> tuple[list, dict]:
    """(records, summary) of a batch --report file."""
    records, summary = [], {}
    for line in text.splitlines():
        if line.strip():
            item = json.loads(line)
            if item.get("type") == "summary":
                summary = item
            else:
                records.append(item)
    return records, summary
