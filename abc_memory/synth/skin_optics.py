"""Skin colour from a two-layer optical model of skin, lit by the scene's illuminant and seen by a camera.

The generator's skin model. It is *not* the detectors' rule (a box in YCrCb): tones come from the
physics of light in skin, fall wherever that puts them, and are judged by CIELAB and the individual
typology angle (ITA°), the measure dermatology uses for constitutive skin colour.

The model (per wavelength, 400-700 nm in 10 nm steps):

* **epidermis**: a thin absorbing layer, Beer-Lambert, crossed on the way in and out
  (``epidermis_passes``): ``mu_a = f_mel * mu_a,mel + (1 - f_mel) * mu_a,base`` with the eumelanin
  absorption of the melanosome interior ``mu_a,mel = 6.6e11 * lambda^-3.33`` cm^-1 and the bloodless
  baseline ``mu_a,base = 0.244 + 85.3 * exp(-(lambda - 154) / 66.2)`` cm^-1 (both S. L. Jacques,
  "Skin optics", Oregon Medical Laser Center News, 1998);
* **dermis**: a semi-infinite scattering layer, Kubelka-Munk diffuse reflectance
  ``R = 1 + K/S - sqrt((K/S)^2 + 2 K/S)`` with ``K = 2 mu_a`` and ``S = mu_s'``: blood (oxy- and
  deoxy-haemoglobin, 150 g/L, 64 500 g/mol, molar extinction compiled by S. Prahl from Gratzer and
  Kollias, omlc.org/spectra/hemoglobin) at volume fraction ``f_blood`` and saturation ``s_o2`` over the
  baseline; reduced scattering ``mu_s' = 46.0 * (lambda / 500 nm)^-1.421`` cm^-1 (the skin average of
  S. L. Jacques, "Optical properties of biological tissues: a review", Phys. Med. Biol. 58, R37, 2013);
* **surface**: a spectrally flat reflectance of the stratum corneum (``surface_reflectance``; Fresnel
  at normal incidence for keratin, n ~ 1.55, is 0.047).

Colour: the reflectance spectrum times the illuminant, integrated against the CIE 1931 2° colour
matching functions, to XYZ, then to linear sRGB (IEC 61966-2-1 matrix). The scene's illuminant is a
Planckian radiator of a colour temperature drawn per scene (warm lamps to daylight); the camera white
balances part of the way (``white_balance``: 0 = none, 1 = complete von Kries). CIELAB and ITA° are
taken of the reflectance under D65 (as skin colorimetry reports them).

The melanin fractions span Jacques' ranges (light 1.3-6.3 %, moderately pigmented 11-16 %, darkly
pigmented 18-43 %); with the epidermis thickness below the model gives ITA° from about +60 (very light)
to about -45 (dark), the span measured on people (Chardon et al. 1991; Del Bino and Bernerd 2013: very
light > 55°, dark < -30°).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

# wavelengths of every table below (nm)
WAVELENGTHS = np.arange(400.0, 701.0, 10.0)

# CIE 1931 2° standard observer, x-bar, y-bar, z-bar at 400, 410, ..., 700 nm (CIE 015:2004, Table T.4)
CMF_1931 = np.array([
    [0.014310, 0.000396, 0.067850], [0.043510, 0.001210, 0.207400], [0.134380, 0.004000, 0.645600],
    [0.283900, 0.011600, 1.385600], [0.348280, 0.023000, 1.747060], [0.336200, 0.038000, 1.772110],
    [0.290800, 0.060000, 1.669200], [0.195360, 0.090980, 1.287640], [0.095640, 0.139020, 0.812950],
    [0.032010, 0.208020, 0.465180], [0.004900, 0.323000, 0.272000], [0.009300, 0.503000, 0.158200],
    [0.063270, 0.710000, 0.078250], [0.165500, 0.862000, 0.042160], [0.290400, 0.954000, 0.020300],
    [0.433450, 0.994950, 0.008750], [0.594500, 0.995000, 0.003900], [0.762100, 0.952000, 0.002100],
    [0.916300, 0.870000, 0.001650], [1.026300, 0.757000, 0.001100], [1.062200, 0.631000, 0.000800],
    [1.002600, 0.503000, 0.000340], [0.854450, 0.381000, 0.000190], [0.642400, 0.265000, 0.000050],
    [0.447900, 0.175000, 0.000020], [0.283500, 0.107000, 0.000000], [0.164900, 0.061000, 0.000000],
    [0.087400, 0.032000, 0.000000], [0.046770, 0.017000, 0.000000], [0.022700, 0.008210, 0.000000],
    [0.011359, 0.004102, 0.000000],
])

# CIE standard illuminant D65, relative spectral power at 400, 410, ..., 700 nm (CIE 015:2004, Table T.1)
D65_SPD = np.array([
    82.7549, 91.4860, 93.4318, 86.6823, 104.865, 117.008, 117.812, 114.861, 115.923, 108.811, 109.354,
    107.802, 104.790, 107.689, 104.405, 104.046, 100.000, 96.3342, 95.7880, 88.6856, 90.0062, 89.5991,
    87.6987, 83.2886, 83.6992, 80.0268, 80.2146, 82.2778, 78.2842, 69.7213, 71.6091,
])

# Molar extinction coefficients of haemoglobin in water, cm^-1 / (mol/L), at 400, 410, ..., 700 nm
# (S. Prahl's compilation of W. B. Gratzer and N. Kollias, omlc.org/spectra/hemoglobin/summary.html)
HBO2_EXTINCTION = np.array([
    266232, 466840, 480360, 214120, 103292, 62816, 44480, 33209.2, 26629.2, 23684.4, 20932.8, 20035.2,
    24202.4, 39956.8, 53236, 43016, 32613.2, 44496, 50104, 14400.8, 3200, 1506, 942, 610, 442, 368, 319.6,
    294, 277.6, 276, 290,
])
HB_EXTINCTION = np.array([
    223296, 303956, 407560, 528600, 413280, 103292, 23388.8, 16156.4, 14550, 16684, 20035.2, 25773.6,
    31589.6, 39036.4, 46592, 53412, 53788, 45072, 37020, 28324.4, 14677.2, 9443.6, 6509.6, 5148.8, 4345.2,
    3750.12, 3226.56, 2795.12, 2407.92, 2051.96, 1794.28,
])
HB_GRAMS_PER_LITRE = 150.0  # whole blood (Prahl, ibid.)
HB_GRAMS_PER_MOLE = 64500.0  # Prahl, ibid.

# XYZ (D65 white) -> linear sRGB (IEC 61966-2-1)
XYZ_TO_SRGB = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])
SRGB_TO_XYZ = np.linalg.inv(XYZ_TO_SRGB)
# second radiation constant of Planck's law, nm K
PLANCK_C2_NM_K = 1.4388e7


@dataclass(frozen=True)
class SkinOpticsConfig:
    """The two-layer model's fixed parameters and the ranges people's skin is drawn from."""

    # epidermis thickness (cm): 60 um, within the 50-100 um of most body sites; with the melanin range
    # below it reproduces the measured ITA span (about +60 to -45)
    epidermis_cm: float = 0.006
    # light crosses the epidermis on the way in and on the way out
    epidermis_passes: float = 2.0
    # Kubelka-Munk K per absorption coefficient (diffuse light travels about twice the layer's depth)
    km_k_per_mua: float = 2.0
    # dermis reduced scattering mu_s' = a * (lambda / 500 nm)^-b (Jacques 2013, skin: a = 46.0 /cm, b = 1.421)
    scatter_a_per_cm: float = 46.0
    scatter_b: float = 1.421
    # spectrally flat reflectance of the skin surface (stratum corneum; Fresnel for n ~ 1.55 is 0.047)
    surface_reflectance: float = 0.045
    # epidermal melanin volume fraction, drawn log-uniformly: Jacques' 1.3 % (light) to 43 % (darkly
    # pigmented); log-uniform gives each factor of pigmentation the same share, light to dark
    melanin_fraction: tuple[float, float] = (0.013, 0.43)
    # dermal blood volume fraction (Jacques: 0.2-7 %; the palm and fingers are well perfused)
    blood_fraction: tuple[float, float] = (0.015, 0.05)
    # haemoglobin oxygen saturation of the dermal blood (arterial and venous mixed)
    oxygen_saturation: tuple[float, float] = (0.6, 0.9)


@dataclass(frozen=True)
class IlluminantConfig:
    """The scene's light: a Planckian radiator of a drawn colour temperature, white balanced in part."""

    # correlated colour temperature (K), drawn uniformly in mired (1e6 / K), the scale on which people
    # see warm/cool steps as equal: 2700 K (warm lamps) to 6500 K (daylight)
    cct_k: tuple[float, float] = (2700.0, 6500.0)
    # how far the camera's white balance corrects the light (0: none, 1: a white surface comes out
    # neutral); consumer auto white balance leaves warm light warm
    white_balance: tuple[float, float] = (0.4, 0.9)


@dataclass(frozen=True)
class SkinTone:
    """One person's skin: the model's parameters, its reflectance colour (D65) and ITA°."""

    melanin: float
    blood: float
    saturation: float
    lab: tuple[float, float, float]  # CIELAB of the reflectance under D65
    ita_deg: float
    linear_rgb: tuple[float, float, float]  # linear sRGB of the reflectance under D65 (white = 1)

    def to_json(self) -> dict:
        return {"model": "two-layer melanin/haemoglobin (Jacques 1998; Prahl; Kubelka-Munk dermis)",
                "melanin_fraction": round(self.melanin, 5), "blood_fraction": round(self.blood, 5),
                "oxygen_saturation": round(self.saturation, 4), "lab_d65": [round(v, 3) for v in self.lab],
                "ita_deg": round(self.ita_deg, 3), "srgb_d65": [round(v, 4) for v in encode_srgb(self.linear_rgb)]}


@dataclass(frozen=True)
class Illuminant:
    """The scene's light as the camera records it."""

    cct_k: float
    white_balance: float
    gains: tuple[float, float, float]  # the camera's white-balance gains (linear RGB)
    cast: tuple[float, float, float]  # linear RGB a white surface is recorded as (luminance 1)

    def to_json(self) -> dict:
        return {"kind": "planckian", "cct_k": round(self.cct_k, 1), "white_balance": round(self.white_balance, 4),
                "cast": [round(c, 5) for c in self.cast]}


# ----------------------------------------------------------------------------------------- spectra


def planck_spd(cct_k: float) -> np.ndarray:
    """Relative spectral power of a black body at ``cct_k`` on :data:`WAVELENGTHS` (peak-free scale)."""
    lam = WAVELENGTHS
    spd = lam**-5.0 / np.expm1(PLANCK_C2_NM_K / (lam * float(cct_k)))
    return spd / spd[WAVELENGTHS == 560.0][0]


def skin_reflectance(melanin: float, blood: float, saturation: float,
                     config: SkinOpticsConfig = SkinOpticsConfig()) -> np.ndarray:
    """Diffuse reflectance spectrum (0..1) of skin on :data:`WAVELENGTHS` (see the module docstring)."""
    lam = WAVELENGTHS
    mua_mel = 6.6e11 * lam**-3.33
    mua_base = 0.244 + 85.3 * np.exp(-(lam - 154.0) / 66.2)
    mua_epi = melanin * mua_mel + (1.0 - melanin) * mua_base
    molar = HB_GRAMS_PER_LITRE / HB_GRAMS_PER_MOLE
    mua_blood = math.log(10.0) * molar * (saturation * HBO2_EXTINCTION + (1.0 - saturation) * HB_EXTINCTION)
    mua_derm = blood * mua_blood + (1.0 - blood) * mua_base
    mus = config.scatter_a_per_cm * (lam / 500.0) ** -config.scatter_b
    q = config.km_k_per_mua * mua_derm / mus
    r_derm = 1.0 + q - np.sqrt(q * q + 2.0 * q)
    t_epi = np.exp(-mua_epi * config.epidermis_cm * config.epidermis_passes)
    rs = config.surface_reflectance
    return rs + (1.0 - rs) ** 2 * t_epi * r_derm


def spectrum_xyz(reflectance: np.ndarray, spd: np.ndarray = D65_SPD) -> np.ndarray:
    """XYZ of a reflectance under an illuminant, scaled so that a perfect white has Y = 1."""
    k = 1.0 / float((spd * CMF_1931[:, 1]).sum())
    return k * ((np.asarray(reflectance)[:, None] * spd[:, None]) * CMF_1931).sum(axis=0)


@lru_cache(maxsize=1)
def d65_white() -> tuple[float, float, float]:
    return tuple(float(v) for v in spectrum_xyz(np.ones_like(WAVELENGTHS)))


# ---------------------------------------------------------------------------------- colour spaces


def xyz_to_lab(xyz, white=None) -> np.ndarray:
    """CIELAB of XYZ (``[..., 3]``) relative to ``white`` (D65 by default)."""
    w = np.asarray(d65_white() if white is None else white, float)
    t = np.asarray(xyz, float) / w
    d = 6.0 / 29.0
    f = np.where(t > d**3, np.cbrt(t), t / (3 * d * d) + 4.0 / 29.0)
    return np.stack([116.0 * f[..., 1] - 16.0, 500.0 * (f[..., 0] - f[..., 1]), 200.0 * (f[..., 1] - f[..., 2])], -1)


def lab_to_xyz(lab, white=None) -> np.ndarray:
    w = np.asarray(d65_white() if white is None else white, float)
    lab = np.asarray(lab, float)
    fy = (lab[..., 0] + 16.0) / 116.0
    fx, fz = fy + lab[..., 1] / 500.0, fy - lab[..., 2] / 200.0
    d = 6.0 / 29.0
    f = np.stack([fx, fy, fz], -1)
    t = np.where(f > d, f**3, 3 * d * d * (f - 4.0 / 29.0))
    return t * w


def linear_rgb_to_lab(rgb) -> np.ndarray:
    """CIELAB (D65) of linear sRGB colours ``[..., 3]``."""
    return xyz_to_lab(np.asarray(rgb, float) @ SRGB_TO_XYZ.T)


def lab_to_linear_rgb(lab) -> np.ndarray:
    return lab_to_xyz(lab) @ XYZ_TO_SRGB.T


def encode_srgb(linear) -> np.ndarray:
    """sRGB transfer function (IEC 61966-2-1) of linear values, clipped to [0, 1]."""
    v = np.clip(np.asarray(linear, float), 0.0, 1.0)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1 / 2.4) - 0.055)


def decode_srgb(encoded) -> np.ndarray:
    v = np.clip(np.asarray(encoded, float), 0.0, 1.0)
    return np.where(v <= 0.04045, v / 12.92, np.power((v + 0.055) / 1.055, 2.4))


def ita_deg(lab) -> float:
    """Individual typology angle: atan((L* - 50) / b*) in degrees (Chardon et al. 1991)."""
    return float(math.degrees(math.atan2(float(lab[0]) - 50.0, float(lab[2]))))


# -------------------------------------------------------------------------------------- sampling


def skin_tone(melanin: float, blood: float, saturation: float,
              config: SkinOpticsConfig = SkinOpticsConfig()) -> SkinTone:
    xyz = spectrum_xyz(skin_reflectance(melanin, blood, saturation, config))
    lab = xyz_to_lab(xyz)
    rgb = XYZ_TO_SRGB @ xyz
    return SkinTone(float(melanin), float(blood), float(saturation), tuple(float(v) for v in lab), ita_deg(lab),
                    tuple(float(v) for v in rgb))


def sample_skin(rng: np.random.Generator, config: SkinOpticsConfig = SkinOpticsConfig()) -> SkinTone:
    """One person's skin, light to dark (see :class:`SkinOpticsConfig` for the ranges)."""
    lo, hi = config.melanin_fraction
    melanin = math.exp(rng.uniform(math.log(lo), math.log(hi)))
    blood = float(rng.uniform(*config.blood_fraction))
    sat = float(rng.uniform(*config.oxygen_saturation))
    return skin_tone(melanin, blood, sat, config)


def sample_illuminant(rng: np.random.Generator, config: IlluminantConfig = IlluminantConfig()) -> Illuminant:
    lo, hi = sorted(config.cct_k)
    mired = rng.uniform(1e6 / hi, 1e6 / lo)
    return make_illuminant(1e6 / mired, float(rng.uniform(*config.white_balance)))


def make_illuminant(cct_k: float, white_balance: float) -> Illuminant:
    white = XYZ_TO_SRGB @ spectrum_xyz(np.ones_like(WAVELENGTHS), planck_spd(cct_k))
    white = np.maximum(white, 1e-4)
    gains = (white[1] / white) ** float(white_balance)  # green channel fixed, as cameras do
    cast = gains * white
    cast = cast / float(np.dot([0.2126, 0.7152, 0.0722], cast))
    return Illuminant(float(cct_k), float(white_balance), tuple(float(g) for g in gains),
                      tuple(float(c) for c in cast))


def camera_rgb(reflectance: np.ndarray, illuminant: Illuminant) -> np.ndarray:
    """Linear RGB the camera records for a reflectance spectrum under ``illuminant`` (luminance-normalised
    the same way as :attr:`Illuminant.cast`)."""
    spd = planck_spd(illuminant.cct_k)
    raw = XYZ_TO_SRGB @ spectrum_xyz(reflectance, spd)
    white = XYZ_TO_SRGB @ spectrum_xyz(np.ones_like(WAVELENGTHS), spd)
    norm = float(np.dot([0.2126, 0.7152, 0.0722], np.asarray(illuminant.gains) * white))
    return np.asarray(illuminant.gains) * raw / norm


def skin_albedo(tone: SkinTone, illuminant: Illuminant, config: SkinOpticsConfig = SkinOpticsConfig()):
    """The renderer's albedo (sRGB-encoded, 0..1) for ``tone`` such that, once the frame gets the
    illuminant's cast (:func:`abc_memory.synth.realism.apply_realism`), the skin shows the colour the
    spectral model gives under that light (every other material gets the cast alone, von Kries)."""
    rgb = camera_rgb(skin_reflectance(tone.melanin, tone.blood, tone.saturation, config), illuminant)
    return tuple(float(v) for v in encode_srgb(rgb / np.asarray(illuminant.cast)))


@lru_cache(maxsize=4)
def skin_gamut(config: SkinOpticsConfig = SkinOpticsConfig(), n_melanin: int = 14) -> np.ndarray:
    """Linear sRGB (D65) of tones across the model's whole range: ``[n, 3]``."""
    lo, hi = config.melanin_fraction
    out = []
    for m in np.exp(np.linspace(math.log(lo), math.log(hi), n_melanin)):
        for b in np.linspace(*config.blood_fraction, 3):
            for s in np.linspace(*config.oxygen_saturation, 2):
                out.append(skin_tone(float(m), float(b), float(s), config).linear_rgb)
    return np.asarray(out)
