# The default request mix of `permweb loadtest` (pass your own with --mix FILE, YAML or JSON).
#
# Every key is a field of GET /api/v1/render (the same names as `permweb render`; an unknown
# name is refused before anything is sent).  Each request draws every field on its own,
# from the seeded generator (--seed), in one of two forms:
#   field: {uniform: [low, high]}              a number drawn uniformly in [low, high]
#   field: {choice_a: weight, choice_b: weight} one value, with probability weight / sum
# A field not listed keeps the API's default.  `method` is not a render field: the share of
# GET (query parameters) and POST (JSON body) requests.
#
# This mix: the built-in MRI head from any angle, mostly shaded composites at the form's
# 256 px, some projections, both filters, the head's presets, a few small and large frames.
method: {GET: 3, POST: 1}
volume: {mri_head: 1}
rx: {uniform: [-180, 180]}
ry: {uniform: [-180, 180]}
rz: {uniform: [-45, 45]}
mode: {composite: 6, mip: 2, minip: 1, average: 1}
filter: {trilinear: 3, zoh: 1}
tf: {mri_head: 3, mri_brain: 2, grey: 1}
shading: {true: 2, false: 1}
size: {128: 2, 256: 5, 512: 1}
format: {png: 4, gif: 1}
