a:
  d: -1
  n: 5.0
  e: gzip
  v: [1, 2]
  zz: 1
m: [1
