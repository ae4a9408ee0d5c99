# nerfdyn object table: label k = the k-th entry below (1-based), 0 = background.
# This default matches nerfdyn_sim's palette (pusher red first, then the object hues in palette order,
# 36 degrees apart, S = V = 0.9). Tune it for real lighting with `hsv_tool` (see its --help).
#
# hsv: one or more inclusive boxes in OpenCV 8-bit HSV units: h 0..179 (= degrees / 2), s and v 0..255.
#      A hue range [lo, hi] with lo > hi wraps around 0 (red). A pixel takes the first entry that matches.
#      Palette hues sit 18 units apart; +-7 leaves a 3-unit gap between neighbours. s >= 90 rejects the
#      gray table and white background (s ~ 0); v >= 40 keeps shaded faces (v >= 137 in the sim).
# min_area: drop connected components smaller than this many pixels (per view); 0 = keep everything.
# rgb: nominal color in [0, 1] (informational, for visualization).
objects:
  - name: red
    role: pusher
    hsv:
      - {h: [173, 7], s: [90, 255], v: [40, 255]}
    min_area: 0
    rgb: [0.9, 0.09, 0.09]
  - name: orange
    role: object
    hsv:
      - {h: [11, 25], s: [90, 255], v: [40, 255]}
    min_area: 0
    rgb: [0.9, 0.576, 0.09]
  - name: yellow
    role: object
    hsv:
      - {h: [29, 43], s: [90, 255], v: [40, 255]}
    min_area: 0
    rgb: [0.738, 0.9, 0.09]
  - name: lime
    role: object
    hsv:
      - {h: [47, 61], s: [90, 255], v: [40, 255]}
    min_area: 0
    rgb: [0.252, 0.9, 0.09]
  - name: green
    role: object
    hsv:
      - {h: [65, 79], s: [90, 255], v: [40, 255]}
    min_area: 0
    rgb: [0.09, 0.9, 0.414]
  - name: cyan
    role: object
    hsv:
      - {h: [83, 97], s: [90, 255], v: [40, 255]}
    min_area: 0
    rgb: [0.09, 0.9, 0.9]
  - name: azure
    role: object
    hsv:
      - {h: [101, 115], s: [90, 255], v: [40, 255]}
    min_area: 0
    rgb: [0.09, 0.414, 0.9]
  - name: blue
    role: object
    hsv:
      - {h: [119, 133], s: [90, 255], v: [40, 255]}
    min_area: 0
    rgb: [0.252, 0.09, 0.9]
  - name: violet
    role: object
    hsv:
      - {h: [137, 151], s: [90, 255], v: [40, 255]}
    min_area: 0
    rgb: [0.738, 0.09, 0.9]
  - name: magenta
    role: object
    hsv:
      - {h: [155, 169], s: [90, 255], v: [40, 255]}
    min_area: 0
    rgb: [0.9, 0.09, 0.576]
