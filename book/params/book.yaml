# Profile "book": papermill parameters per notebook (file stem -> {name: value}).
# Every notebook also receives `profile: book`. Values here override the notebook's
# parameters cell; anything not listed keeps the notebook's default.
jobs: 1   # one chapter at a time: measured on this 2-core machine, two at once are slower (each chapter
          # already keeps both cores busy; README, 'How long the book takes'); --jobs N on more cores
render:   # what the synthetic suite renders at this profile (geoloss.profiles.Profile)
  purpose: "a 2-core CPU machine: scaled-down data, heads on frozen features"
  frame_scale: 0.05           # of the thesis' image counts
  min_train: 40
  min_test: 20
  min_sequence: 10
  image_scale: {dslr: 0.25, kinect7scenes: 1.0, kinect_turtlebot: 1.0}
  shadows: false
notebooks:
  2.0-primer: {}   # figures only: the same at every profile
  results: {}      # reads the executed chapters: executed last
  # the book's hour (issues 11, 13): retrieval only on the scenes later chapters train on at this
  # profile (2.3's, the lab of 3.x, the West Wing of 0.4), whose features are extracted anyway
  datasets:
    difficulty_retrieval: [kingscollege, uni_meeting, uni_kitchen, uni_conference, uni_coffee, uwa_lab_rich, westwing]
    # and only those are rendered (the book's hour): the other 14 enter the tables by their planned
    # poses — the sizes, the extents and the pose oracle read no image; paper renders them all
    render_scenes: [kingscollege, uni_meeting, uni_kitchen, uni_conference, uni_coffee, uwa_lab_rich, westwing]
  2.1-loss-formulations:
    frame_scale: 0.25    # Chess: 1000 training / 500 test / 500 novel-path frames (the suite's book scale is 1/20)
    seeds: [0, 1, 2]
    loss_ids: ["0", "1", "2", "3", "4", "5", "6", "6*", "7", "8", "9"]
    theta_ids: ["6"]
    reduction_ids: ["6"]   # the proposed loss (paper: ID 0 too); the book's hour
    iterations: 400      # the book's hour: the cpu-shared preset's 600 cost a third more everywhere (ID 0 on
                         # this split: 0.207 m / 9.7° at 400, 0.198 m / 9.2° at 600); 2.2 draws the learning curve
    n_crops: 3           # PoseNet's random 224 crops: each training frame's centre crop and two random ones
                         # (the README's performance table: what they buy against the centre crop alone)
  2.2-hyperparameters:
    frame_scale: 0.25
    seeds: [0, 1, 2]
    scales: []           # the book's hour: the thesis' rotation-factor axis alone (2.1's runs); paper: [0.5, 2.0]
    beta_scales: [1.0, 0.01, 0.003, 0.001]   # 3 decades; 1 and 0.003 are 2.1's runs (the book's hour: 0.1 and 0.0003 dropped)
    curve_budgets: [200, 800]   # half and twice the book's 400 (2.1's runs)
    iterations: 400
    n_crops: 3           # chapter 2.1's runs (the same Chess features)
  2.3-benchmark:
    # the chapter's budget (≤ 20 min cold on 2 cores, after 2.1; the whole book ≤ 1 h): the six
    # scenes of tab:cumhists — University's Meeting, Kitchen, Conference and Coffee Room (the
    # claim's group), Cambridge's King's College and 7Scenes' Chess at 2.1's scale (its ID 0 and
    # ID 6 runs are 2.1's); Office, Shop Facade and the rest at paper only (with Average¹);
    # 6 scenes × 2 losses × 3 seeds; Geometric and Bayesian PoseNet on Chess (LSTM PoseNet, 4×
    # a PoseNet run: at paper only; its cost row is measured all the same)
    scenes: [chess, kingscollege, uni_meeting, uni_kitchen, uni_conference, uni_coffee]
    frame_scales: {chess: 0.25}
    other_methods: [geometric, bayesian]
    other_scenes: [chess]
    max_queries: 20      # the structure-based column: SIFT + PnP on 20 test frames a scene
    seeds: [0, 1, 2]
    iterations: 400
    n_crops: 3           # chapter 2.1's (its Chess runs are 2.1's)
    cost_batch: 32
    cost_batches: [1, 32]
    cost_runs: 2
  # refinement (issue 13): chapter 2.1's Chess networks (ID 0, ID 6, seed 0: cached runs) refined
  4.1-refinement:
    frame_scale: 0.25
    iterations: 400
    n_crops: 3           # chapter 2.1's Chess networks
    max_queries: 60      # the book's hour: 60 test frames refined (paper: every one)
    scan_stations: 6
    scan_face_px: 160
    scan_photo_px: 480
    mesh_depth: 8
    sweep_queries: 20    # the book's hour
    sweep_candidates: [8, 16, 32, 64]
    sweep_widths: [160, 320]
    sweep_sample_rounds: 6
    sweep_match_rounds: 3
  # issue 13: the lab scanned from 6 stations, every variant, 3 seeds, the network of 2.x's regime
  0.1-lidar-renders:
    stations: 6
    face_px: 160
    photo_px: 480
    depth: 8
    variants: ["photoreal (the true scene)", "Poisson mesh, scan colours", "Poisson mesh, sparse scan", "Poisson mesh, photo colours", "true surface, scan colours"]
    # the book's hour: the network on the gap's two sets; the localiser maps every variant;
    # paper trains the network on every one
    network_variants: ["photoreal (the true scene)", "Poisson mesh, scan colours"]
    seeds: [0, 1, 2]
    iterations: 400
    max_queries: 30      # the book's hour: its SIFT + PnP column on 30 test frames a set
  0.2-building-photogrammetry: {frames: 40, camera_scale: 0.25, stride: 10}
  0.3-room-photogrammetry-plain: {frames: 120, camera_scale: 0.25}
  # 1.1's SfM timing study at 25 and 50 frames, exhaustive matching at 25 only (the book's hour; paper: 100 to 1000)
  1.1-room-photogrammetry-rich: {n_sequences: 10, frames: 12, camera_scale: 0.25, stride: 10, test_sequences: 3, seeds: [0, 1, 2], iterations: 300, timing_frames: [25, 50], timing_scale: 0.25, timing_exhaustive_max: 25, building_frames: 40, building_stride: 10, photo_frames: 120}
  scenes: {sfm_frames: 100, sfm_size: 480}   # the book's hour: 100 frames a survey (exhaustive pairs 4950, not 11 175)
  # navigation (issue 12): the three chapters ≤ 15 min together; the network in the regime of 2.x
  # the hallway's camera localiser (issue 23): a 12-station scan along the hallway, its depth-9 mesh, 120 places
  0.4-amcl-baseline: {fps: 3.0, camera_scale: 0.5, max_particles: 5000, iterations: 400, scan_stations: 12, scan_face_px: 160, scan_photo_px: 480, mesh_depth: 9, retrieval_places: 120}
  3.1-simple-paths: {fps: 10.0, camera_scale: 0.5, iterations: 400}
  3.2-compound-paths: {fps: 5.0, camera_scale: 0.5, n_tasks: 10, iterations: 400}
  # the book's hour: the localisers the goal is not judged by (the network's, SIFT + PnP) drive every 2nd of the 20 pairs
  3.3-video-to-robot: {n_sequences: 10, frames: 12, camera_scale: 0.25, stride: 10, test_sequences: 3, scan_stations: 6, scan_face_px: 160, scan_photo_px: 480, mesh_depth: 8, iterations: 400, robot_views: 500, retrieval_places: 120, localise_first: 30.0, n_tasks: 20, others_every: 2}
  # the book's hour: four rendered walks of 20 frames (the recipe, not a thesis table; paper: 15 × 220)
  your-own-room: {n_sequences: 4, frames: 20, camera_scale: 0.25, iterations: 400}
