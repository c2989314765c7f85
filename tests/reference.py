"""An independent plain-loop NumPy float64 implementation of docs/method.md §1.

Written from the spec's formulas with explicit loops and no shared code with
pimax.core.rule, so the two can be compared.
"""

import math

import numpy as np


class RefLearner:

  def __init__(self, n_s, n_a):
    self.S, self.A = n_s, n_a
    self.p = [1.0 / n_s] * n_s
    self.delta = [[[1.0 / n_s] * n_s for _ in range(n_a)] for _ in range(n_s)]
    self.alpha = [[1.0 / n_a] * n_a for _ in range(n_s)]
    self.n = 0
    self.n_sa = [[0] * n_a for _ in range(n_s)]

  def q(self, s, t, alpha):
    return sum(alpha[s][a] * self.delta[s][a][t] for a in range(self.A))

  def F(self, alpha):
    S, A = self.S, self.A
    q = [[self.q(s, t, alpha) for t in range(S)] for s in range(S)]
    r = [sum(self.p[s] * q[s][t] for s in range(S)) for t in range(S)]
    out = [[0.0] * A for _ in range(S)]
    for s in range(S):
      for a in range(A):
        acc = 0.0
        for t in range(S):
          acc += self.delta[s][a][t] * math.log2(q[s][t] / r[t])
        out[s][a] = self.p[s] * acc
    return out

  def update(self, s, a, s_next, eta, floor=1e-6):
    S, A = self.S, self.A
    k = self.n + 1
    m = self.n_sa[s][a] + 1
    for t in range(S):
      self.p[t] = k / (k + 1) * self.p[t] + (1.0 if t == s_next else 0.0) / (k + 1)
      self.delta[s][a][t] = m / (m + 1) * self.delta[s][a][t] + (1.0 if t == s_next else 0.0) / (m + 1)
    self.n_sa[s][a] = m
    self.n = k
    F = self.F(self.alpha)
    new = []
    for x in range(S):
      mean = sum(self.alpha[x][b] * F[x][b] for b in range(A))
      row = [self.alpha[x][b] + eta * self.alpha[x][b] * (F[x][b] - mean) for b in range(A)]
      # Clamp to the floor, renormalise; where something was clamped, rescale
      # only the mass above the floor so the clamped entries stay at the floor.
      clamped = any(v < floor for v in row)
      row = [max(v, floor) for v in row]
      if clamped:
        above = sum(v - floor for v in row)
        new.append([floor + (v - floor) * (1.0 - floor * A) / above for v in row])
      else:
        tot = sum(row)
        new.append([v / tot for v in row])
    self.alpha = new

  def pi(self):
    S = self.S
    total = 0.0
    q = [[self.q(s, t, self.alpha) for t in range(S)] for s in range(S)]
    r = [sum(self.p[s] * q[s][t] for s in range(S)) for t in range(S)]
    for s in range(S):
      for t in range(S):
        if q[s][t] > 0:
          total += self.p[s] * q[s][t] * math.log2(q[s][t] / r[t])
    return total

  def arrays(self):
    return dict(p=np.array(self.p), delta=np.array(self.delta), alpha=np.array(self.alpha),
                n=np.array(self.n), n_sa=np.array(self.n_sa))
