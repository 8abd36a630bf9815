"""The report formats CI systems read, shared by ``validate`` and ``batch``.

A command hands its results over as :class:`Case` objects, one per input (validate's file, batch's
record), each with its findings and its failures, and picks a format:

* ``junit``: JUnit XML, one ``<testsuite>`` per command, one ``<testcase>`` per input; an input
  that fails the run has a ``<failure>`` (its findings at the failing severities, or why it
  could not be read or baked), a skipped one ``<skipped>``; the other findings go to the
  testcase's ``<system-out>``. Follows the JUnit schema Jenkins' xunit plugin publishes.
* ``sarif``: SARIF 2.1.0 (OASIS), one run; each finding a result with its rule (the code, its
  meaning and the ``tangentbake explain CODE`` pointer), level error / warning / note, the file
  as the physical location, a glTF JSON pointer as a logical location, and the finding's whole
  location under ``properties``.
* ``github``: GitHub Actions workflow commands, one line per finding:
  ``::error file=PATH,title=CODE::MESSAGE`` (``warning``, ``notice`` for infos), property and
  message values escaped as the runner expects (``%25``, ``%0D``, ``%0A``, and in properties
  ``%3A``, ``%2C``). No line: the inputs are images and binary meshes.
* ``gitlab``: a GitLab Code Quality report: a JSON array of issues with ``description``,
  ``check_name``, ``fingerprint`` (unique, stable across runs), ``severity`` (error: major,
  warning: minor, info: info) and ``location.path`` with ``location.lines.begin`` 1 (the format
  requires a line; a binary input has none, so the first).

``text``, ``json`` and ``jsonl`` are each command's own (its report as it is); paths in every
format are the command's, relative where the command's are (run from the repository root for
GitLab and GitHub to place them).
"""

from __future__ import annotations

import json
import re
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from .. import __version__

FORMATS = ("text", "json", "jsonl", "junit", "sarif", "github", "gitlab")
CI_FORMATS = ("junit", "sarif", "github", "gitlab")
SARIF_SCHEMA = "https://docs.oasis-open.org/sarif/sarif/v2.1.0/errata01/os/schemas/sarif-schema-2.1.0.json"
SARIF_LEVEL = {"error": "error", "warning": "warning", "info": "note"}
GITHUB_COMMAND = {"error": "error", "warning": "warning", "info": "notice"}
GITLAB_SEVERITY = {"error": "major", "warning": "minor", "info": "info"}
RANK = {"error": 0, "warning": 1, "info": 2}


@dataclass
class Case:
    """One input of a run.

    path: as the command reports it. status: ``passed``, ``failed`` (it fails the run: findings at
    a failing severity, or a problem) or ``skipped``. findings: dicts with code, severity,
    message, location. problems: (code, message) pairs that are not findings (an unreadable
    input, a failed bake), always errors. note: why it was skipped, or a status word to show.
    """

    path: str
    status: str = "passed"
    findings: list = field(default_factory=list)
    problems: list = field(default_factory=list)
    seconds: float = 0.0
    note: str = ""


@dataclass
class Run:
    """What a command ran: its name (``validate``, ``batch``), its cases, the severities that
    fail it, its exit code and the rules (code -> (severity, meaning)) its results refer to."""

    command: str
    cases: list
    failing: tuple = ("error",)
    exit_code: int = 0
    rules: dict = field(default_factory=dict)
    seconds: float = 0.0


def render(fmt: str, run: Run) -> str:
    """The report of ``run`` in one of CI_FORMATS, ending with a newline (empty when a line
    format has nothing to say)."""
    if fmt == "junit":
        return junit(run)
    if fmt == "sarif":
        return json.dumps(sarif(run), indent=2, ensure_ascii=False) + "\n"
    if fmt == "github":
        lines = github(run)
        return "".join(line + "\n" for line in lines)
    if fmt == "gitlab":
        return json.dumps(gitlab(run), indent=2, ensure_ascii=False) + "\n"
    raise ValueError(f"not a CI format: {fmt}")


def _where(location: dict) -> str:
    parts = []
    for key in ("pointer", "primitive", "image"):
        if key in location:
            parts.append(f"{key} {location[key]}")
    if "mip" in location:
        parts.append(f"mip {location['mip']}")
    if "region" in location:
        x0, y0, x1, y1 = location["region"]
        parts.append(f"texels x {x0}..{x1 - 1}, y {y0}..{y1 - 1}")
    return f" [{'; '.join(parts)}]" if parts else ""


def _issues(case: Case):
    """(code, severity, message, location) of every finding and problem of a case."""
    for code, message in case.problems:
        yield code, "error", message, {}
    for f in case.findings:
        yield f["code"], f["severity"], f["message"], f.get("location", {})


# --- JUnit XML ----------------------------------------------------------------------------------


def _seconds(value: float) -> str:
    return f"{max(0.0, float(value)):.3f}"


def _clean(text) -> str:
    """``text`` with the characters XML 1.0 cannot hold at all replaced by U+FFFD."""
    return "".join(
        c if c in "\t\n\r" or (" " <= c <= "\ud7ff") or ("\ue000" <= c <= "\ufffd") or c >= "\U00010000" else "\ufffd"
        for c in str(text)
    )


def _xml_text(text) -> str:
    from xml.sax.saxutils import escape  # lazy: it imports urllib.request, http.client and email (40 ms)

    return escape(_clean(text))


def _attr(text) -> str:
    from xml.sax.saxutils import quoteattr

    return quoteattr(_clean(text))


def junit(run: Run) -> str:
    failures = sum(1 for c in run.cases if c.status == "failed")
    skipped = sum(1 for c in run.cases if c.status == "skipped")
    total = _seconds(run.seconds or sum(c.seconds for c in run.cases))
    name = f"tangentbake {run.command}"
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<testsuites name={_attr(name)} tests="{len(run.cases)}" failures="{failures}" errors="0" time="{total}">',
        f'  <testsuite name={_attr(name)} tests="{len(run.cases)}" failures="{failures}" errors="0" '
        f'skipped="{skipped}" time="{total}" version={_attr(__version__)}>',
    ]
    for case in run.cases:
        head = f'    <testcase name={_attr(case.path)} classname={_attr("tangentbake." + run.command)} time="{_seconds(case.seconds)}"'
        failing = [i for i in _issues(case) if i[1] in run.failing]
        others = [i for i in _issues(case) if i[1] not in run.failing]
        body = []
        if case.status == "skipped":
            body.append(f"      <skipped message={_attr(case.note or 'skipped')}/>")
        elif case.status == "failed":
            first = failing[0] if failing else (case.note or "failed", "error", case.note or "failed", {})
            text = "\n".join(f"{s} {c}: {m}{_where(loc)}" for c, s, m, loc in failing) or first[2]
            body.append(
                f"      <failure type={_attr(first[0])} message={_attr(f'{first[0]}: {first[2]}')}>{_xml_text(text)}</failure>"
            )
        if others:
            text = "\n".join(f"{s} {c}: {m}{_where(loc)}" for c, s, m, loc in others)
            body.append(f"      <system-out>{_xml_text(text)}</system-out>")
        lines.append(head + (">" if body else "/>"))
        if body:
            lines.extend(body)
            lines.append("    </testcase>")
    lines.append("  </testsuite>")
    lines.append("</testsuites>")
    return "\n".join(lines) + "\n"


# --- SARIF 2.1.0 --------------------------------------------------------------------------------


def artifact_uri(path: str) -> str:
    """A SARIF artifact URI: a relative path as a relative reference (each segment
    percent-encoded), an absolute one as a file: URI."""
    if Path(path).is_absolute():
        return Path(path).as_uri()
    return "/".join(urllib.parse.quote(part) for part in PurePosixPath(*Path(path).parts).parts)


def sarif(run: Run) -> dict:
    codes = sorted({code for case in run.cases for code, *_ in _issues(case)})
    index = {code: i for i, code in enumerate(codes)}
    rules = []
    for code in codes:
        severity, meaning = run.rules.get(code, ("error", code))
        rules.append(
            {
                "id": code,
                "name": "".join(part.capitalize() for part in code.split("_")),
                "shortDescription": {"text": meaning},
                "help": {"text": f"tangentbake explain {code}"},
                "defaultConfiguration": {"level": SARIF_LEVEL[severity]},
            }
        )
    results = []
    for case in run.cases:
        for code, severity, message, location in _issues(case):
            where = {"physicalLocation": {"artifactLocation": {"uri": artifact_uri(case.path)}}}
            if "pointer" in location:
                where["logicalLocations"] = [{"fullyQualifiedName": location["pointer"], "kind": "member"}]
            result = {
                "ruleId": code,
                "ruleIndex": index[code],
                "level": SARIF_LEVEL[severity],
                "message": {"text": message + _where(location)},
                "locations": [where],
            }
            if location:
                result["properties"] = {"location": location}
            results.append(result)
    return {
        "$schema": SARIF_SCHEMA,
        "version": "2.1.0",
        "runs": [
            {
                "tool": {"driver": {"name": "tangentbake", "version": __version__, "rules": rules}},
                "invocations": [{"executionSuccessful": run.exit_code in (0, 1), "exitCode": run.exit_code}],
                "results": results,
            }
        ],
    }


# --- GitHub workflow commands -------------------------------------------------------------------


def _escape_data(text: str) -> str:
    return text.replace("%", "%25").replace("\r", "%0D").replace("\n", "%0A")


def _escape_property(text: str) -> str:
    return _escape_data(text).replace(":", "%3A").replace(",", "%2C")


def github(run: Run) -> list[str]:
    lines = []
    for case in run.cases:
        for code, severity, message, location in _issues(case):
            properties = f"file={_escape_property(case.path)},title={_escape_property(code)}"
            lines.append(f"::{GITHUB_COMMAND[severity]} {properties}::{_escape_data(message + _where(location))}")
    return lines


# --- GitLab Code Quality ------------------------------------------------------------------------


def _repository_path(path: str) -> str:
    """GitLab places an issue by its path relative to the repository: an absolute path inside the
    current folder (the job's checkout) is made relative to it; others stay as they are."""
    given = Path(path)
    if given.is_absolute():
        try:
            given = given.relative_to(Path.cwd())
        except ValueError:
            pass
    return PurePosixPath(*given.parts).as_posix()


def gitlab(run: Run) -> list[dict]:
    import hashlib  # here: only GitLab's fingerprints need it (bake's summary would pay 5 ms)

    issues = []
    seen: dict[str, int] = {}
    for case in run.cases:
        for code, severity, message, location in _issues(case):
            key = json.dumps([case.path, code, location, message], sort_keys=True, ensure_ascii=False)
            digest = hashlib.blake2b(key.encode("utf-8"), digest_size=16).hexdigest()
            seen[digest] = seen.get(digest, 0) + 1
            if seen[digest] > 1:  # the same finding twice: still one fingerprint each
                digest = hashlib.blake2b(f"{key}#{seen[digest]}".encode("utf-8"), digest_size=16).hexdigest()
            issues.append(
                {
                    "description": f"{code}: {message}{_where(location)}",
                    "check_name": code,
                    "fingerprint": digest,
                    "severity": GITLAB_SEVERITY[severity],
                    "location": {"path": _repository_path(case.path), "lines": {"begin": 1}},
                }
            )
    return issues


# --------------------------------------------------------------------------- colour in a terminal
#
# validate's and batch's text reports are coloured only for a person at a terminal: when the
# stream is a terminal and NO_COLOR is unset or empty (https://no-color.org: any non-empty value
# turns colour off); FORCE_COLOR set to anything but "", "0" or "false" turns it on where the
# stream is not a terminal (CI logs that render ANSI colour). NO_COLOR wins over FORCE_COLOR.
# Only the report's own structure is painted (severity words, counts, exit codes), never the
# text of a message.

ANSI = {"error": "\x1b[31m", "warning": "\x1b[33m", "ok": "\x1b[32m", "info": "\x1b[36m"}
RESET = "\x1b[0m"


def colour_enabled(stream, environ=None) -> bool:
    """Whether text written to ``stream`` gets colour."""
    import os

    environ = os.environ if environ is None else environ
    if environ.get("NO_COLOR", ""):
        return False
    force = environ.get("FORCE_COLOR")
    if force is not None and force.strip().lower() not in ("", "0", "false"):
        return True
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def paint(text: str, style: str) -> str:
    return f"{ANSI[style]}{text}{RESET}"


_FINDING_LINE = re.compile(r"^(  )(error|warning|info)(\s+)([A-Z][A-Z0-9_]*)(:)")  # validate: "  error   CODE:"
_UNREADABLE_LINE = re.compile(r"^(  )(unreadable)(\s)")
_RECORD_LINE = re.compile(r"^(.+?: )(error|warning|info)( )([A-Z][A-Z0-9_]*)(:)")  # batch: "path: error CODE:"
_FAILED_LINE = re.compile(r"^(.+?: )(failed)(: )")
_COUNTS_LINE = re.compile(r"^(  -> |\d+ file\(s\): |batch: )")
_COUNT = re.compile(r"\b(\d+) (error\(s\)|warning\(s\)|unreadable|failed|ok)(?!\w)")
_EXIT = re.compile(r"\bexit (\d+)$")


def colourize(text: str) -> str:
    """validate's or batch's text report (or batch's summary line) with ANSI colour: errors and
    failures red, warnings yellow, infos cyan, ok counts and exit 0 green; zero counts plain."""
    out = []
    for line in text.split("\n"):
        found = _FINDING_LINE.match(line) or _RECORD_LINE.match(line)
        if found:
            lead, severity, gap, code, colon = found.groups()
            line = lead + paint(severity, severity) + gap + paint(code, severity) + colon + line[found.end() :]
        elif _UNREADABLE_LINE.match(line) or _FAILED_LINE.match(line):
            found = _UNREADABLE_LINE.match(line) or _FAILED_LINE.match(line)
            lead, word, rest = found.groups()
            line = lead + paint(word, "error") + rest + line[found.end() :]
        elif _COUNTS_LINE.match(line):
            head = _COUNTS_LINE.match(line).group(0)
            clean = not any(int(m.group(1)) for m in _COUNT.finditer(line[len(head) :]) if m.group(2) != "ok")

            def count(match, clean=clean):
                n, what = int(match.group(1)), match.group(2)
                if what == "error(s)" and clean:
                    return paint(match.group(0), "ok")  # nothing wrong: the first count says so in green
                style = "ok" if what == "ok" else "warning" if what.startswith("warning") else "error"
                return paint(match.group(0), style) if n else match.group(0)

            line = head + _COUNT.sub(count, line[len(head) :])
            line = _EXIT.sub(lambda m: "exit " + paint(m.group(1), "ok" if m.group(1) == "0" else "error"), line)
        out.append(line)
    return "\n".join(out)
