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

"""
The periodic basis of the learned profiles (kite_mpc.residual) and its least squares.

phi(sigma) on sigma = s / L of a closed path: hat functions on M nodes (piecewise linear) or
a Fourier series of M / 2 harmonics; a profile is phi(sigma) . theta, its weights theta
from forgetting least squares in information form (:class:`ForgettingLeastSquares`).
Pure numpy, no ROS.
"""

import math

import numpy as np


def basis(kind, size, sigma):
    """Return phi(sigma), shape (len(sigma), size): the periodic basis at s / L = sigma."""
    if kind == 'hat':    # periodic piecewise-linear interpolation on `size` nodes
        if isinstance(sigma, int):
            sigma = float(sigma)
        i, j, w = hat_places(size, sigma)
        out = np.zeros((np.size(w), size))
        rows = np.arange(np.size(w))
        out[rows, i] = 1.0 - w
        out[rows, j] += w
        return out
    sigma = np.mod(np.atleast_1d(np.asarray(sigma, dtype=float)), 1.0)
    harmonics = (size - 1) // 2
    k = np.arange(1, harmonics + 1)
    arg = 2.0 * math.pi * np.outer(sigma, k)
    out = np.zeros((sigma.size, size))
    out[:, 0] = 1.0
    out[:, 1:1 + harmonics] = np.cos(arg)
    out[:, 1 + harmonics:1 + 2 * harmonics] = np.sin(arg)
    return out


def hat_places(size, sigma):
    """
    Return (i, j, w): the hat basis at ``sigma`` is 1 - w at node i, w at j = i + 1 mod size.

    Arrays of the places of ``sigma``; of one place (scalars, no arrays built: each sample,
    where the kite is) for a float.
    """
    if isinstance(sigma, float):
        x = (sigma % 1.0) * size
        i = math.floor(x)
        w = x - i
        i %= size
        return i, (i + 1) % size, w
    x = np.mod(np.atleast_1d(np.asarray(sigma, dtype=float)), 1.0) * size
    below = np.floor(x)
    i = below.astype(int) % size
    return i, (i + 1) % size, x - below


def at_places(places, weights):
    """Return the hat profile of node ``weights`` at ``places`` (:func:`hat_places`)."""
    i, j, w = places
    return (1.0 - w) * weights[i] + w * weights[j]


def profile(kind, size, sigma, weights):
    """Return basis(kind, size, sigma) @ ``weights``, shape (len(sigma),), without the matrix."""
    if kind != 'hat':
        return basis(kind, size, sigma) @ weights
    return np.atleast_1d(at_places(hat_places(size, sigma), np.asarray(weights, dtype=float)))


class ForgettingLeastSquares:
    """Forgetting least squares in information form over the basis (one profile)."""

    def __init__(self, size, ridge):
        self.size, self.ridge = size, ridge
        self.clear()

    def clear(self):
        self.R = np.zeros((self.size, self.size))
        self.b = np.zeros(self.size)
        self._theta = np.zeros(self.size)
        self._dirty = False      # theta is solved when asked for, once per update
        self.sq = 0.0            # forgetting sum of squared innovations (and its weight)
        self.sq_weight = 0.0
        self.before = 0.0        # ... of the targets themselves (the residual before)

    def age(self, forget):
        """Forget as a sample would (a refused one): the estimate ages, R and b alike."""
        self.R *= forget
        self.b *= forget
        self.before *= forget
        self.sq *= forget
        self.sq_weight *= forget
        self._dirty = True

    def add(self, phi, y, forget):
        innovation = y - float(phi @ self.theta)
        self.R *= forget
        self.b *= forget
        self.R += np.outer(phi, phi)
        self.b += phi * y
        self.sq = forget * self.sq + innovation * innovation
        self.before = forget * self.before + y * y
        self.sq_weight = forget * self.sq_weight + 1.0
        self._dirty = True
        return innovation

    @property
    def theta(self):
        """Return the weights (R + eps I)^-1 b (solved once per update)."""
        if self._dirty:
            self._theta = np.linalg.solve(self.R + self.ridge * np.eye(self.size), self.b)
            self._dirty = False
        return self._theta

    @property
    def rms(self):
        """Return (RMS of the targets, RMS of the innovations) [units of y]."""
        w = max(self.sq_weight, 1e-12)
        return math.sqrt(self.before / w), math.sqrt(self.sq / w)

    def state(self):
        return dict(R=self.R.tolist(), b=self.b.tolist(), sq=self.sq, before=self.before,
                    sq_weight=self.sq_weight)

    def load(self, data):
        R, b = np.asarray(data['R'], dtype=float), np.asarray(data['b'], dtype=float)
        if R.shape != (self.size, self.size) or b.shape != (self.size,) \
                or not (np.all(np.isfinite(R)) and np.all(np.isfinite(b))):
            raise ValueError('the saved profile does not match the basis')
        self.R, self.b = R, b
        self.sq, self.before = float(data['sq']), float(data['before'])
        self.sq_weight = float(data['sq_weight'])
        self._dirty = True
