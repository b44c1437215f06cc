m:
  l:
    - c
    - a
  v:
    - .5
    - 0o7
    - -0x1
