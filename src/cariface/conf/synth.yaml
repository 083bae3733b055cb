# python -m cariface.synth out=DIR num_samples=N seed=S [key=value ...]
# The synthetic caricature world (cariface.synth, docs/synthetic.md). Every key
# below except out/num_samples/seed/progress/force is a generator setting; all of them
# except `workers` key the dataset (same settings + seed -> identical labels).
defaults:
  - _self_
  - override hydra/hydra_logging: none
  - override hydra/job_logging: none

out: null                  # required: dataset folder (release layout, resumable)
num_samples: 8000          # the paper's 6K artist : 2K augmented proportions via artist_fraction
seed: 0
progress: true
force: false               # true: write into a non-empty folder that is not a synthetic set (overwrites its list files)

face_model: null           # null: the built-in model (cariface.assets); or an .npz path (synth.world.load_face_model_file)
image_size: 224            # square images, pixels
test_fraction: 0.1         # share of samples in the test lists (deterministic by index)
artist_fraction: 0.75      # domain mix: "artist" (strong exaggeration, stylised) vs "augmented" (milder, photo-like)
basis_cache: true          # keep the encoded basis DRs under $CARIFACE_CACHE/synth (faster start-up); changes no sample
workers: 1                 # processes (each with its own GL context); does not change any sample
batch_size: 64             # shapes decoded per sparse solve (fixed chunks of indices)
image_format: jpg          # jpg (like the release) | png (lossless, slower to write)
jpeg_quality: 95           # cv2 JPEG quality 1-100 (image_format=jpg)
png_compression: 1         # cv2 PNG level 0-9 (image_format=png)
encode: basis              # basis: blend per-basis DRs (fast) | exact: encode every sampled face
paint_size: 256            # side of the per-sample albedo map, pixels
contour_threshold: 0.05    # camera-frame normal z above which a contour landmark keeps its fixed vertex
contour_front: 0.15        # candidate lines continued to this fraction of the landmark's angle (null: template lines)
contour_top: template      # contour points 0-2 / 14-16: template (BFM's) | eye_corner (300-W: from the eye corners' height)
max_rotation: 1.0          # soft cap of per-vertex DR rotation, radians
max_log_stretch: 1.0       # soft cap of the per-vertex log-stretch (Frobenius norm)

pose:                      # degrees; truncated normals
  yaw_std: 30.0
  max_yaw: 60.0
  pitch_std: 10.0
  max_pitch: 25.0
  roll_std: 8.0
  max_roll: 20.0
  fill: [0.5, 0.9]         # face size / image side
  jitter: 0.08             # centre offset, fraction of the side

looks:                     # look weights per domain: painted | cel | ink | photo
  artist: {painted: 0.45, cel: 0.3, ink: 0.25}
  augmented: {photo: 0.85, painted: 0.15}

exaggeration:              # per domain; python defaults in cariface.synth.shapes.DEFAULT_EXAGGERATION (docs/synthetic.md)
  artist:
    global_gain: [1.6, 2.8]
    region_gain: 0.8
    region_scale: 0.45
    asymmetry: 0.25
    bumps: [2, 6]
    bump_stretch: 0.2
    bump_rotation: 0.12
    bump_width: [0.3, 0.8]
    id_scale: 1.0
    exp_scale: 1.0
    focus: [1, 2]
    focus_scale: [0.4, 1.0]
    mouth_open: 0.7        # synth-3: share of open mouths / grins (0: synth-2)
    mouth_open_sd: [2.5, 6.0]
    grin_sd: [1.0, 3.0]
  augmented:
    global_gain: [1.0, 1.6]
    region_gain: 0.3
    region_scale: 0.1
    asymmetry: 0.08
    bumps: [0, 2]
    bump_stretch: 0.08
    bump_rotation: 0.04
    bump_width: [0.3, 0.8]
    id_scale: 1.0
    exp_scale: 1.0
    focus: [0, 1]
    focus_scale: [0.1, 0.3]
    mouth_open: 0.4
    mouth_open_sd: [1.5, 4.0]
    grin_sd: [0.5, 2.0]

head:                      # synth-3 head extras (synth-2: hair_volume [1.0, 1.15], hair_height [0.9, 1.1], ears 0)
  hair_volume: [1.1, 1.5]  # hair mass half-width / half the face width
  hair_height: [1.0, 1.25]
  ears: 0.7                # probability of ears beside the face
  ear_size: [0.7, 1.1]

accessories:               # in front of the face (cariface.synth.accessories); off by default, old sets unchanged
  glasses: 0.0             # probability of a pair of glasses (frames around the eyes, the near temple)
  sunglasses: 0.3          # of those, the share with dark lenses
  hat: 0.0                 # probability of a hat (brimmed or a cap), its edge above the brows
teeth:                     # rows of teeth in open mouths (cariface.synth.teeth); off by default, old sets unchanged
  rows: 0.0                # probability that the mouth cap is painted with teeth (visible when the mouth is open)
  lower: 0.6               # of those, the share with a lower row too
  tongue: 0.4              # of those, the share with a tongue
fringe:                    # hair hanging over the forehead (cariface.synth.fringe); off by default, old sets unchanged
  p: 0.0                   # probability of a fringe on a head with hair
  length: [0.4, 1.1]       # how far its tips reach: fraction of the way from the mesh's top to the brows' top
  swept: 0.4               # share of fringes swept to one side

hydra:
  run:
    dir: .                 # write nothing of Hydra's own into the cwd
  output_subdir: null
  job:
    chdir: false
