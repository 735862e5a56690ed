"""NIST StRD nonlinear-regression problems: file parser, models and analytic Jacobians.

Each ``tests/data/<Name>.dat`` holds the model formula, two starting points, the certified
parameters and residual sum of squares, and the data. The models are written out here by hand
with their analytic Jacobians; ``MODEL_TEXT`` stores each file's formula (whitespace removed) so
that a test can check the hand-written model against the file it claims to implement.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DATA_DIR = Path(__file__).resolve().parents[1] / "data"
#: Number of significant digits of the certified values; LRE is capped there.
CERTIFIED_DIGITS = 11.0

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


@dataclass(frozen=True)
class Problem:
    """One NIST StRD nonlinear regression problem."""

    name: str
    model_text: str  # the formula as printed in the file, whitespace removed
    start1: np.ndarray
    start2: np.ndarray
    certified: np.ndarray
    certified_sd: np.ndarray
    certified_rss: float
    x: np.ndarray
    y: np.ndarray

    @property
    def n_params(self) -> int:
        return self.certified.size

    def model(self, b: np.ndarray) -> np.ndarray:
        return _models(self.name)[0](np.asarray(b, dtype=float), self.x)

    def residual(self, b: np.ndarray) -> np.ndarray:
        """Residuals ``model(b) − y``, shape (m,)."""
        return self.model(b) - self.y

    def jacobian(self, b: np.ndarray) -> np.ndarray:
        """Analytic Jacobian of :meth:`residual`, shape (m, n)."""
        return _models(self.name)[1](np.asarray(b, dtype=float), self.x)


def parse(path: Path) -> Problem:
    """Parse one StRD ``.dat`` file."""
    lines = path.read_text().splitlines()
    start1, start2, cert, sd = [], [], [], []
    for line in lines:
        match = re.match(
            rf"\s*b(\d+)\s*=\s*({_NUMBER})\s+({_NUMBER})\s+({_NUMBER})\s+({_NUMBER})", line
        )
        if match:
            assert int(match.group(1)) == len(start1) + 1, f"{path.name}: parameter order"
            for store, group in zip((start1, start2, cert, sd), range(2, 6), strict=True):
                store.append(float(match.group(group)))
    rss_line = next(ln for ln in lines if ln.startswith("Residual Sum of Squares:"))
    rss = float(rss_line.split(":")[1])
    # model formula: from the line starting "y =" (or "y  =") in the Model section up to "+  e"
    model_start = next(i for i, ln in enumerate(lines) if ln.startswith("Model:"))
    formula = []
    for ln in lines[model_start + 1 :]:
        text = ln.strip()
        if text.startswith("y") and "=" in text or formula:
            formula.append(text)
            if text.endswith("e"):
                break
    model_text = re.sub(r"\s+", "", " ".join(formula))
    # data: the last header line "Data:   y   x" followed by numeric pairs
    header = max(i for i, ln in enumerate(lines) if re.match(r"Data:\s+y\s+x\s*$", ln))
    data = np.array(
        [[float(v) for v in ln.split()] for ln in lines[header + 1 :] if ln.strip()], dtype=float
    )
    n_obs_line = next(ln for ln in lines if "Number of Observations:" in ln)
    assert data.shape == (int(n_obs_line.split(":")[1]), 2), f"{path.name}: data shape"
    return Problem(
        name=path.stem,
        model_text=model_text,
        start1=np.array(start1),
        start2=np.array(start2),
        certified=np.array(cert),
        certified_sd=np.array(sd),
        certified_rss=rss,
        x=data[:, 1],
        y=data[:, 0],
    )


def load_all() -> list[Problem]:
    """All problems in ``tests/data``, sorted by name."""
    return [parse(p) for p in sorted(DATA_DIR.glob("*.dat"))]


def lre(value: np.ndarray, certified: np.ndarray) -> np.ndarray:
    """Log relative error −log10(|b − c|/|c|), capped at :data:`CERTIFIED_DIGITS`."""
    value = np.asarray(value, dtype=float)
    certified = np.asarray(certified, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.abs(value - certified) / np.abs(certified)
        out = -np.log10(rel)
    out = np.where(np.isfinite(value), out, 0.0)
    return np.clip(np.nan_to_num(out, nan=0.0, posinf=CERTIFIED_DIGITS), 0.0, CERTIFIED_DIGITS)


# ----------------------------------------------------------------------------- models
Model = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _exp_rise(b, x):
    return b[0] * (1.0 - np.exp(-b[1] * x))


def _exp_rise_jac(b, x):
    e = np.exp(-b[1] * x)
    return np.column_stack([1.0 - e, b[0] * x * e])


def _chwirut(b, x):
    return np.exp(-b[0] * x) / (b[1] + b[2] * x)


def _chwirut_jac(b, x):
    q = b[1] + b[2] * x
    f = np.exp(-b[0] * x) / q
    return np.column_stack([-x * f, -f / q, -x * f / q])


def _danwood(b, x):
    return b[0] * x ** b[1]


def _danwood_jac(b, x):
    p = x ** b[1]
    return np.column_stack([p, b[0] * p * np.log(x)])


def _gauss(b, x):
    return (
        b[0] * np.exp(-b[1] * x)
        + b[2] * np.exp(-((x - b[3]) ** 2) / b[4] ** 2)
        + b[5] * np.exp(-((x - b[6]) ** 2) / b[7] ** 2)
    )


def _gauss_jac(b, x):
    e = np.exp(-b[1] * x)
    cols = [e, -b[0] * x * e]
    for a, c, w in ((b[2], b[3], b[4]), (b[5], b[6], b[7])):
        d = x - c
        gauss = np.exp(-(d**2) / w**2)
        cols += [gauss, a * gauss * 2.0 * d / w**2, a * gauss * 2.0 * d**2 / w**3]
    return np.column_stack(cols)


def _rational(num_degree: int, den_degree: int) -> tuple[Model, Model]:
    def parts(b, x):
        powers = x[:, None] ** np.arange(max(num_degree, den_degree) + 1)
        num = powers[:, : num_degree + 1] @ b[: num_degree + 1]
        den = 1.0 + powers[:, 1 : den_degree + 1] @ b[num_degree + 1 :]
        return powers, num, den

    def model(b, x):
        _, num, den = parts(b, x)
        return num / den

    def jac(b, x):
        powers, num, den = parts(b, x)
        f = num / den
        return np.column_stack(
            [powers[:, : num_degree + 1] / den[:, None]]
            + [-(f / den)[:, None] * powers[:, 1 : den_degree + 1]]
        )

    return model, jac


def _lanczos(b, x):
    return b[0] * np.exp(-b[1] * x) + b[2] * np.exp(-b[3] * x) + b[4] * np.exp(-b[5] * x)


def _lanczos_jac(b, x):
    cols = []
    for a, k in ((b[0], b[1]), (b[2], b[3]), (b[4], b[5])):
        e = np.exp(-k * x)
        cols += [e, -a * x * e]
    return np.column_stack(cols)


def _mgh09(b, x):
    return b[0] * (x**2 + x * b[1]) / (x**2 + x * b[2] + b[3])


def _mgh09_jac(b, x):
    q = x**2 + x * b[2] + b[3]
    p = x**2 + x * b[1]
    f = b[0] * p / q
    return np.column_stack([p / q, b[0] * x / q, -f * x / q, -f / q])


def _mgh17(b, x):
    return b[0] + b[1] * np.exp(-x * b[3]) + b[2] * np.exp(-x * b[4])


def _mgh17_jac(b, x):
    e4 = np.exp(-x * b[3])
    e5 = np.exp(-x * b[4])
    return np.column_stack([np.ones_like(x), e4, e5, -b[1] * x * e4, -b[2] * x * e5])


def _misra1b(b, x):
    return b[0] * (1.0 - (1.0 + b[1] * x / 2.0) ** -2)


def _misra1b_jac(b, x):
    q = 1.0 + b[1] * x / 2.0
    return np.column_stack([1.0 - q**-2, b[0] * x * q**-3])


def _misra1c(b, x):
    return b[0] * (1.0 - (1.0 + 2.0 * b[1] * x) ** -0.5)


def _misra1c_jac(b, x):
    q = 1.0 + 2.0 * b[1] * x
    return np.column_stack([1.0 - q**-0.5, b[0] * x * q**-1.5])


_CUBIC = _rational(3, 3)
_QUADRATIC = _rational(2, 2)

#: name -> (model(b, x), jacobian(b, x))
MODELS: dict[str, tuple[Model, Model]] = {
    "BoxBOD": (_exp_rise, _exp_rise_jac),
    "Chwirut1": (_chwirut, _chwirut_jac),
    "Chwirut2": (_chwirut, _chwirut_jac),
    "DanWood": (_danwood, _danwood_jac),
    "Gauss1": (_gauss, _gauss_jac),
    "Gauss2": (_gauss, _gauss_jac),
    "Gauss3": (_gauss, _gauss_jac),
    "Hahn1": _CUBIC,
    "Kirby2": _QUADRATIC,
    "Lanczos1": (_lanczos, _lanczos_jac),
    "Lanczos3": (_lanczos, _lanczos_jac),
    "MGH09": (_mgh09, _mgh09_jac),
    "MGH17": (_mgh17, _mgh17_jac),
    "Misra1a": (_exp_rise, _exp_rise_jac),
    "Misra1b": (_misra1b, _misra1b_jac),
    "Misra1c": (_misra1c, _misra1c_jac),
    "Thurber": _CUBIC,
}

_GAUSS_TEXT = "y=b1*exp(-b2*x)+b3*exp(-(x-b4)**2/b5**2)+b6*exp(-(x-b7)**2/b8**2)+e"
_CUBIC_TEXT = "y=(b1+b2*x+b3*x**2+b4*x**3)/(1+b5*x+b6*x**2+b7*x**3)+e"
_LANCZOS_TEXT = "y=b1*exp(-b2*x)+b3*exp(-b4*x)+b5*exp(-b6*x)+e"

#: The formula each model above implements, as printed in the file (whitespace removed).
MODEL_TEXT: dict[str, str] = {
    "BoxBOD": "y=b1*(1-exp[-b2*x])+e",
    "Chwirut1": "y=exp[-b1*x]/(b2+b3*x)+e",
    "Chwirut2": "y=exp(-b1*x)/(b2+b3*x)+e",
    "DanWood": "y=b1*x**b2+e",
    "Gauss1": _GAUSS_TEXT,
    "Gauss2": _GAUSS_TEXT,
    "Gauss3": _GAUSS_TEXT,
    "Hahn1": _CUBIC_TEXT,
    "Kirby2": "y=(b1+b2*x+b3*x**2)/(1+b4*x+b5*x**2)+e",
    "Lanczos1": _LANCZOS_TEXT,
    "Lanczos3": _LANCZOS_TEXT,
    "MGH09": "y=b1*(x**2+x*b2)/(x**2+x*b3+b4)+e",
    "MGH17": "y=b1+b2*exp[-x*b4]+b3*exp[-x*b5]+e",
    "Misra1a": "y=b1*(1-exp[-b2*x])+e",
    "Misra1b": "y=b1*(1-(1+b2*x/2)**(-2))+e",
    "Misra1c": "y=b1*(1-(1+2*b2*x)**(-.5))+e",
    "Thurber": _CUBIC_TEXT,
}


# ----------------------------------------------------------------------------- MGH10 (Meyer)
# MGH10 is not among the files in tests/data (the project's copy of the StRD holds 17 problems).
# Its 16 observations, starting points and certified values are transcribed from the StRD page;
# ``test_mgh10_transcription`` checks them: the certified residual sum of squares is reproduced
# to 11 digits at the certified parameters, which a wrong digit in the data would break.


def _mgh10(b: np.ndarray, x: np.ndarray) -> np.ndarray:
    return b[0] * np.exp(b[1] / (x + b[2]))


def _mgh10_jac(b: np.ndarray, x: np.ndarray) -> np.ndarray:
    e = np.exp(b[1] / (x + b[2]))
    return np.column_stack([e, b[0] * e / (x + b[2]), -b[0] * b[1] * e / (x + b[2]) ** 2])


TRANSCRIBED_MODELS: dict[str, tuple[Model, Model]] = {"MGH10": (_mgh10, _mgh10_jac)}


def _models(name: str) -> tuple[Model, Model]:
    return MODELS[name] if name in MODELS else TRANSCRIBED_MODELS[name]


MGH10 = Problem(
    name="MGH10",
    model_text="y=b1*exp[b2/(x+b3)]+e",
    start1=np.array([2.0, 400000.0, 25000.0]),
    start2=np.array([0.02, 4000.0, 250.0]),
    certified=np.array([5.6096364710e-03, 6.1813463463e03, 3.4522363462e02]),
    certified_sd=np.array([1.5687892471e-04, 2.3309021107e01, 7.8486103508e-01]),
    certified_rss=8.7945855171e01,
    x=np.arange(50.0, 126.0, 5.0),
    y=np.array(
        [34780.0, 28610.0, 23650.0, 19630.0, 16370.0, 13720.0, 11540.0, 9744.0]
        + [8261.0, 7030.0, 6005.0, 5147.0, 4427.0, 3820.0, 3307.0, 2872.0]
    ),
)
