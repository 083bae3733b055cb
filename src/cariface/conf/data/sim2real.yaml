# The synthetic world and crops of the sim-to-real recipes (+experiment=demo and transfer both pick
# it): the synth-3 world at 128 px with caricature proportions, the real annotators' contour-top
# convention, short necks and clothes, fringes; training crops whose scale and centre vary, and
# art-filter re-drawings. Each experiment sets the set's size (synthetic.num_samples).
# What each part is: docs/data.md ("World presets"); what it did on real caricatures: docs/sim2real.md
defaults:
  - synthetic
  - _self_

synthetic:
  seed: 0
  image_size: 128
  workers: 2
  contour_top: eye_corner  # contour points 0-2 / 14-16 where real annotators put them (cariface.assets.conventions)
  exaggeration:            # caricature proportions (cariface.synth.shapes.PROPORTION_WARPS)
    artist: {proportions: 0.8}
    augmented: {proportions: 0.5, proportion_scale: 0.5}
  body:                    # short necks, dressed shoulders, collars and suits (cariface.synth.looks)
    neck_length: [-0.15, 0.3]
    shoulder_width: [1.0, 1.8]
    collar: 0.5
    suit: 0.4
  fringe:                  # hair over the forehead on half the heads with hair (cariface.synth.fringe)
    p: 0.5
image_size: 128
crop_jitter: 0.08          # the crop's centre and scale vary, so the network reads the face, not the crop
crop_scale_jitter: 0.2     # crop side 1.2 x (1 +- 0.2) of the landmark box
augment:
  style_p: 0.3             # art filters re-draw the crops (cariface.data.styles)
  rotate: 10.0
