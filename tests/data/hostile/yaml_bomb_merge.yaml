version: 1
name: hostile
model: monopod
# 40 levels of a mapping holding the previous one twice: 2^40 paths. PyYAML shares
# the nodes (loading is instant); merging the case into the base walked every path
tune:
  m0: &m0 {x: 1, y: 1}
  m1: &m1 {x: *m0, y: *m0}
  m2: &m2 {x: *m1, y: *m1}
  m3: &m3 {x: *m2, y: *m2}
  m4: &m4 {x: *m3, y: *m3}
  m5: &m5 {x: *m4, y: *m4}
  m6: &m6 {x: *m5, y: *m5}
  m7: &m7 {x: *m6, y: *m6}
  m8: &m8 {x: *m7, y: *m7}
  m9: &m9 {x: *m8, y: *m8}
  m10: &m10 {x: *m9, y: *m9}
  m11: &m11 {x: *m10, y: *m10}
  m12: &m12 {x: *m11, y: *m11}
  m13: &m13 {x: *m12, y: *m12}
  m14: &m14 {x: *m13, y: *m13}
  m15: &m15 {x: *m14, y: *m14}
  m16: &m16 {x: *m15, y: *m15}
  m17: &m17 {x: *m16, y: *m16}
  m18: &m18 {x: *m17, y: *m17}
  m19: &m19 {x: *m18, y: *m18}
  m20: &m20 {x: *m19, y: *m19}
  m21: &m21 {x: *m20, y: *m20}
  m22: &m22 {x: *m21, y: *m21}
  m23: &m23 {x: *m22, y: *m22}
  m24: &m24 {x: *m23, y: *m23}
  m25: &m25 {x: *m24, y: *m24}
  m26: &m26 {x: *m25, y: *m25}
  m27: &m27 {x: *m26, y: *m26}
  m28: &m28 {x: *m27, y: *m27}
  m29: &m29 {x: *m28, y: *m28}
  m30: &m30 {x: *m29, y: *m29}
  m31: &m31 {x: *m30, y: *m30}
  m32: &m32 {x: *m31, y: *m31}
  m33: &m33 {x: *m32, y: *m32}
  m34: &m34 {x: *m33, y: *m33}
  m35: &m35 {x: *m34, y: *m34}
  m36: &m36 {x: *m35, y: *m35}
  m37: &m37 {x: *m36, y: *m36}
  m38: &m38 {x: *m37, y: *m37}
  m39: &m39 {x: *m38, y: *m38}
parameters: {k: 15000, d: 100, m_rw: 1, m_b: 3, m_t: 0.2, I_rw: 0.002, I_b: 0.013, rho_0: 0.2236068}
initial_state: {phase: flight, y_b: 0, z_b: 0.3, y_t: 0.1, z_t: 0.1}
controllers: {wheel: {law: pd, k_p: 40, k_d: 20}, hip: {law: standing_pd, k_p: 40, k_d: 1}}
simulation: *m39
cases:
  a: {simulation: *m39}
