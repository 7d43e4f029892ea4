"""The numbers README.md and docs/ quote are the ones the programs compute (issue 10).

Each quoted number is found by the sentence around it and compared with a fresh run, to the
digits the text gives. Rewording a sentence makes its pattern fail: update both.
"""

import re
from pathlib import Path

import pytest

from sdtrack.experiments.convergence import convergence_study
from sdtrack.experiments.paper import PAPER_RUNS, run
from sdtrack.experiments.wordlength import wordlength_study

ROOT = Path(__file__).resolve().parents[1]


def _quoted(doc: str, pattern: str) -> str:
    text = " ".join((ROOT / doc).read_text().split())  # sentences may wrap
    m = re.search(pattern, text)
    assert m, f"{doc}: no match for {pattern!r}"
    return m.group(1)


def assert_quoted(doc: str, pattern: str, value: float) -> None:
    """The number ``pattern`` captures in ``doc`` is ``value`` to the digits it shows."""
    quoted = _quoted(doc, pattern)
    digits = len(re.sub(r"^0*", "", re.sub(r"e.*$|[.\-]", "", quoted)))
    assert float(f"{value:.{max(digits, 1)}g}") == float(quoted), (doc, pattern, quoted, value)


@pytest.fixture(scope="module")
def wordlength(tmp_path_factory):
    rows = wordlength_study(tmp_path_factory.mktemp("wl"), range(8, 33))
    sd = {r["word_length"]: r["max_error_after_2s_m"] for r in rows if r["controller"] == "sd"}
    best = min(sd.values())
    enough = min(w for w, e in sd.items() if e <= 1.1 * best)  # as `sdtrack wordlength`
    return sd, enough


@pytest.mark.parametrize("doc", ["README.md", "docs/fixed_point.md"])
def test_wordlength_numbers(doc, wordlength):
    sd, enough = wordlength
    assert_quoted(doc, r"\((\d[\d.]*) m at 8 bits", sd[8])
    assert_quoted(doc, r"(\d[\d.]*) m at 12\)", sd[12])
    which = r"needs (\d+) bits" if doc == "README.md" else r"from (\d+) bits \("
    assert int(_quoted(doc, which)) == enough
    if doc != "README.md":
        assert_quoted(doc, r"(\d[\d.]*) m at 11,", sd[11])


def test_convergence_slope(tmp_path):
    slope = convergence_study(tmp_path)["slope"]
    assert_quoted("README.md", r"fitted log-log slope (\d[\d.]*)", slope)


def test_paper_table():
    err = {spec.tag: float(run(spec).metrics()["max_error_after_2s_m"]) for spec in PAPER_RUNS}
    rows = {"ct": r"\| CT law \(27\), no sampling \| - \| ([\d.e-]+) m \|",
            "sd_T30ms": r"\| SD estimator-predictor \(RK4\) \| 30 ms \| \*\*([\d.]+) m\*\* \|",
            "sd_T5ms": r"\| SD estimator-predictor \(RK4\) \| 5 ms \| ([\d.]+) m \|",
            "cthold_T30ms": r"\| CT\+Hold, delay 1 \| 30 ms \| \*\*([\d.]+) m: no tracking",
            "cthold_T5ms": r"\| CT\+Hold, delay 1 \| 5 ms \| ([\d.]+) m \|",
            "sd_T30ms_fixed16": r"\| SD, 16-bit fixed point \(bit-true\) \| 30 ms \| "
                                r"\*\*([\d.]+) m\*\*, no overflow"}
    for tag, pattern in rows.items():
        assert_quoted("README.md", pattern, err[tag])
    about = float(_quoted("README.md", r"\| CT\+Hold, 16-bit fixed point \| 30 ms \| ~(\d+) m"))
    assert abs(err["cthold_T30ms_fixed16"] - about) <= 0.15 * about
    assert_quoted("docs/fixed_point.md", r"steady-state error of ([\d.]+) m, as in float64",
                  err["sd_T30ms_fixed16"])


def test_predictive_numbers():
    """README and docs/predictive.md: the laws under |u| <= (400, 60), V >= 0.5 at 30 ms."""
    from sdtrack.laws import EstimatorPredictor
    from sdtrack.laws.predictive import PredictiveSD
    from sdtrack.laws.steering import SteeringSD
    from sdtrack.model.references import Sinusoid
    from sdtrack.run.simulate import simulate

    ref = Sinusoid.paper()
    x0 = ref.initial_state((10.0, 2.0))
    lim = (400.0, 60.0)

    def err(law, lim=lim):
        return float(simulate(law, ref, x0, 0.03, 3.99, input_limits=lim)
                     .metrics()["max_error_after_2s_m"])

    assert_quoted("README.md", r"saturated afterwards misses by ([\d.]+) m",
                  err(EstimatorPredictor()))
    assert_quoted("README.md", r"steering \(`kind = \"sd_steer\"`\) misses by ([\d.]+) m",
                  err(SteeringSD(lim, 0.5)))
    assert_quoted("README.md", r"at `H = 10` it misses by ([\d.]+) m",
                  err(PredictiveSD(10, limits=lim, v_min=0.5)))
    doc = "docs/predictive.md"
    for pair, pat_s, pat_sat in (((400.0, 60.0), r"it gives ([\d.]+) m against",
                                  r"it gives [\d.]+ m against ([\d.]+) m"),
                                 ((200.0, 40.0), r"([\d.]+) against [\d.]+ m at `\(200",
                                  r"[\d.]+ against ([\d.]+) m at `\(200"),
                                 ((400.0, 30.0), r"([\d.]+) against [\d.]+ m at `\(400, 30",
                                  r"[\d.]+ against ([\d.]+) m at `\(400, 30")):
        assert_quoted(doc, pat_s, err(SteeringSD(pair, 0.5), pair))
        assert_quoted(doc, pat_sat, err(EstimatorPredictor(estimator="exact"), pair))
