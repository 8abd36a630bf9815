"""``batch --validate``: check each output (and its normal maps) with the validate stage.

The batch only adapts: it calls the validate stage's library API on the staged output, before
the output is renamed into place, and turns findings at error level into the file's failure.
"""

from __future__ import annotations

from ..errors import OptionsError


def _api():
    try:
        from .. import validate as api  # noqa: F401
    except ImportError as error:
        raise OptionsError(f"--validate needs the tangentbake validate module, which is not available ({error})") from None
    missing = [name for name in ("validate_file",) if not hasattr(api, name)]
    if missing:
        raise OptionsError("--validate needs the tangentbake validate module's library API "
                           f"({', '.join(missing)}), which this installation does not have")
    return api


def validate_settings() -> dict:
    """The settings the outputs are validated with (part of the manifest's options hash).

    Raises OptionsError before any work when the validate stage is not available.
    """
    _api()
    return {"strict": False}


def validate_output(task: dict, main_file, staged_files) -> dict:
    """Validate one staged output: {"errors", "warnings", "first_error", "findings"}."""
    api = _api()
    report = api.validate_file(main_file)
    findings = [f.as_dict() if hasattr(f, "as_dict") else dict(f) for f in report.findings]
    errors = [f for f in findings if f["severity"] == "error"]
    return {
        "errors": len(errors) + len(report.input_errors),
        "warnings": sum(1 for f in findings if f["severity"] == "warning"),
        "first_error": (errors[0]["code"] + ": " + errors[0]["message"]) if errors else (report.input_errors or [None])[0],
        "findings": findings,
    }
