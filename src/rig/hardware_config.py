"""Config checks of the hardware rig: which DAC output drives each muscle, and volts <-> DAC codes.

Both fail with a RigError that names the config field (`channel_map`, `dac.vref_v`, `calibration`).
"""

from __future__ import annotations

import numpy as np

from src.core.labels import MUSCLES
from src.rig import protocol as P
from src.rig.base import RigError


def channel_map(rows: list, n_modules: int) -> np.ndarray:
    """(n_modules, 3) DAC output (0..15) of each muscle, from the config's `channel_map` rows."""
    table = np.asarray(rows, dtype=object)
    if table.ndim != 2 or table.shape[1] != 3 or table.shape[0] < n_modules:
        raise RigError(f"channel_map: need at least {n_modules} rows of 3 outputs "
                       f"({'/'.join(MUSCLES)}), got {rows!r}")
    out = np.zeros((n_modules, 3), dtype=int)
    for m in range(n_modules):
        for c in range(3):
            ch = table[m, c]
            if isinstance(ch, bool) or not isinstance(ch, int) or not 0 <= ch < P.N_CHANNELS:
                raise RigError(f"channel_map: module {m + 1} {MUSCLES[c]} -> {ch!r}; "
                               f"expected a DAC output 0..{P.N_CHANNELS - 1}")
            out[m, c] = ch
    used = out.ravel().tolist()
    dupes = sorted({ch for ch in used if used.count(ch) > 1})
    if dupes:
        raise RigError(f"channel_map: DAC outputs {dupes} are assigned to more than one muscle")
    return out


class Calibration:
    """Volts <-> DAC codes per output: piecewise linear through measured (code, volts) points.

    Outputs without a table use the ideal LTC1660 transfer, volts = vref * code / 1024.
    """

    def __init__(self, vref_v: float, tables: dict[int, tuple[list[int], list[float]]] | None = None) -> None:
        if not 0 < float(vref_v) <= 5.5:
            raise RigError(f"dac.vref_v: {vref_v!r} is outside the LTC1660's 0..5.5 V")
        self.vref_v = float(vref_v)
        ideal = (np.array([0.0, P.CODE_MAX]), np.array([0.0, self.vref_v * P.CODE_MAX / (P.CODE_MAX + 1)]))
        self._tables = [ideal] * P.N_CHANNELS
        for ch, (codes, volts) in (tables or {}).items():
            ch = int(ch)
            if not 0 <= ch < P.N_CHANNELS:
                raise RigError(f"calibration: output {ch} is not a DAC output 0..{P.N_CHANNELS - 1}")
            c, v = np.asarray(codes, dtype=float), np.asarray(volts, dtype=float)
            if c.shape != v.shape or c.ndim != 1 or len(c) < 2:
                raise RigError(f"calibration: output {ch} needs codes and volts lists of equal length >= 2")
            if not (np.all(np.diff(c) > 0) and np.all(np.diff(v) > 0)):
                raise RigError(f"calibration: output {ch}: codes and volts must both increase strictly")
            if c[0] < 0 or c[-1] > P.CODE_MAX or not np.all(np.isfinite(v)):
                raise RigError(f"calibration: output {ch}: codes outside 0..{P.CODE_MAX} or non-finite volts")
            self._tables[ch] = (c, v)

    @classmethod
    def from_config(cls, dac_cfg: dict, calibration_cfg: dict | None) -> Calibration:
        tables = {int(ch): (t["codes"], t["volts"]) for ch, t in (calibration_cfg or {}).items()}
        return cls(dac_cfg["vref_v"], tables)

    def to_code(self, channel: int, volts: float) -> int:
        codes, table_volts = self._tables[channel]
        return int(np.clip(np.rint(np.interp(volts, table_volts, codes)), 0, P.CODE_MAX))

    def to_volts(self, channel: int, code: int) -> float:
        codes, table_volts = self._tables[channel]
        return float(np.interp(code, codes, table_volts))
