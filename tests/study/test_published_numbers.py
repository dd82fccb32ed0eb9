"""The README's study sections quote the studies' reports word for word: every decimal number there
appears, as written, in a report that a command printed (docs/RESULTS.md, the mechanism study's
report kept in studies/mechanism, the pilots' pages, the first mechanism study's page, or the eq6 study's report)."""

import re
from pathlib import Path

ROOT = Path(__file__).parents[2]
#: The reports the README may quote: each written by `pepso study` (RESULTS.md by `--publish`).
SOURCES = (
    "docs/RESULTS.md",
    "studies/mechanism/report.md",
    "docs/PILOT.md",
    "docs/MECHANISM_SIX_ARMS.md",
    "studies/eq6-pilot/report.md",
    "studies/eq6/report.md",
)
#: A decimal number with its sign and per cent sign, not part of a word, a version or a path.
NUMBER = re.compile(r"(?<![\w.])[-+]?\d+\.\d+%?(?![\w.]*\w)")


def _study_sections(readme: str) -> str:
    start = readme.index("## The paper's protocol as a study")
    return readme[start : readme.index("## Benchmarks", start)]


def quoted_numbers_missing(text: str, sources: str) -> list[str]:
    """The numbers of ``text`` that ``sources`` does not hold as written. The reports print a positive
    difference without its sign, so ``+0.01`` is also found as ``0.01`` (a per cent keeps its sign)."""
    missing = []
    for number in NUMBER.findall(text):
        bare = number[1:] if number.startswith("+") and not number.endswith("%") else number
        if not re.search(rf"(?<![\w.]){re.escape(bare)}(?![\d])", sources):
            missing.append(number)
    return missing


def test_the_check_finds_a_rounded_or_changed_number():
    sources = "difference 0.01435 (+3.9% of 0.3716), 95% CI [0.006973, 0.02172]"
    assert quoted_numbers_missing("+0.01435 (+3.9%), [0.006973, 0.02172] of 0.3716", sources) == []
    assert quoted_numbers_missing("+0.0144 (+3.9%)", sources) == ["+0.0144"]  # rounded: not word for word
    assert quoted_numbers_missing("-3.9%", sources) == ["-3.9%"]  # the sign of a per cent counts
    assert quoted_numbers_missing("0.0143", sources) == ["0.0143"]  # a prefix of a number is not the number
    assert quoted_numbers_missing("torch 2.14.1, commit 38857ac", sources) == []  # versions are not quoted numbers


def test_the_readme_quotes_the_studies_word_for_word():
    readme = (ROOT / "README.md").read_text()
    sources = "\n".join((ROOT / path).read_text() for path in SOURCES)
    assert quoted_numbers_missing(_study_sections(readme), sources) == []
