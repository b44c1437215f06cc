sec:
  d: 1.5
  n: 0x10
  b: true
  s: "hi"
  e: lz4
  v: [1, -2, 3.5e0]
  l: [a, b]
  f: .inf
other: {}
