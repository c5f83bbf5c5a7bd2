# Copyright 2026 kite_mpc developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.


"""A path given as a table of (phi, beta) points: the CSV format ``path.csv_file`` reads."""

import math

import numpy as np


def read_csv_table(csv_file):
    """
    Read a (phi, beta) table; return (phi, beta) arrays [rad].

    Format: lines starting with ``#`` are comments; the first other line is a header
    naming the columns ``phi_deg,beta_deg`` or ``phi_rad,beta_rad``; then one point
    per line, in the order of travel. The curve is closed (a last point equal to the
    first is dropped). Raise ValueError with the file and line on bad input.
    """
    phis, betas = [], []
    scale = None
    with open(csv_file, 'r', encoding='utf-8') as handle:
        for lineno, line in enumerate(handle, 1):
            text = line.strip()
            if not text or text.startswith('#'):
                continue
            cells = [c.strip() for c in text.split(',')]
            if scale is None:
                header = [c.lower() for c in cells]
                if header[:2] == ['phi_deg', 'beta_deg']:
                    scale = math.pi / 180.0
                elif header[:2] == ['phi_rad', 'beta_rad']:
                    scale = 1.0
                else:
                    raise ValueError(
                        f'{csv_file}:{lineno}: header must be "phi_deg,beta_deg" or '
                        f'"phi_rad,beta_rad", got {text!r}')
                continue
            try:
                phi, beta = float(cells[0]), float(cells[1])
            except (IndexError, ValueError):
                raise ValueError(f'{csv_file}:{lineno}: expected two numbers, got {text!r}')
            if not (math.isfinite(phi) and math.isfinite(beta)):
                raise ValueError(f'{csv_file}:{lineno}: non-finite value in {text!r}')
            phis.append(phi * scale)
            betas.append(beta * scale)
    if scale is None:
        raise ValueError(f'{csv_file}: empty table (no header)')
    phi, beta = np.array(phis), np.array(betas)
    if len(phi) > 1 and phi[0] == phi[-1] and beta[0] == beta[-1]:
        phi, beta = phi[:-1], beta[:-1]
    # drop repeated consecutive points (zero-length segments)
    keep = np.ones(len(phi), dtype=bool)
    keep[1:] = (np.diff(phi) != 0.0) | (np.diff(beta) != 0.0)
    phi, beta = phi[keep], beta[keep]
    if len(phi) < 8:
        raise ValueError(f'{csv_file}: a closed path needs at least 8 distinct points, '
                         f'got {len(phi)}')
    return phi, beta


def write_csv_table(csv_file, phi, beta, comment=''):
    """Write (phi, beta) [rad] as a ``phi_deg,beta_deg`` table readable by read_csv_table."""
    with open(csv_file, 'w', encoding='utf-8') as handle:
        for line in comment.splitlines():
            handle.write(f'# {line}\n')
        handle.write('phi_deg,beta_deg\n')
        for p, b in zip(np.degrees(phi), np.degrees(beta)):
            handle.write(f'{p:.8f},{b:.8f}\n')


def _is_clockwise(phi, beta):
    """Return True if a closed (phi, beta) polygon runs clockwise seen from the ground station."""
    # ground-station view: screen x = -phi, screen y = beta. Use the lobe on the
    # screen's right (phi < median), which for an eight and an ellipse alike runs
    # clockwise exactly when the whole path is "clockwise" in the sense of PathParams.
    x = -(phi - np.median(phi))
    y = beta - np.mean(beta)
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    right = (x > 0.0) & (x1 > 0.0)
    area = 0.5 * np.sum(np.where(right, x * y1 - x1 * y, 0.0))
    return area < 0.0
