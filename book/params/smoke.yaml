# Profile "smoke": papermill parameters per notebook (file stem -> {name: value}).
# Every notebook also receives `profile: smoke`. Values here override the notebook's
# parameters cell; anything not listed keeps the notebook's default.
jobs: 1   # one chapter at a time: measured on this 2-core machine, two at once are slower (each chapter
          # already keeps both cores busy; README, 'How long the book takes'); --jobs N on more cores
render:   # what the synthetic suite renders at this profile (geoloss.profiles.Profile)
  purpose: "CI: tiny data, seconds to minutes per chapter"
  frame_scale: 0.005          # of the thesis' image counts
  min_train: 12
  min_test: 6
  min_sequence: 6
  image_scale: {dslr: 0.16666666666666666, kinect7scenes: 0.5, kinect_turtlebot: 0.5}
  shadows: false
notebooks:
  2.0-primer: {}   # figures only: the same at every profile
  results: {}      # reads the executed chapters: executed last
  datasets:
    suite_scenes: [chess, uni_office, shopfacade, uwa_lab_plain, uwa_lab_rich]
    # the plain lab by its planned poses alone: the book's path (it renders only what later chapters use)
    render_scenes: [chess, uni_office, shopfacade, uwa_lab_rich]
    difficulty_retrieval: [chess, uni_office, shopfacade, uwa_lab_rich]
  0.1-lidar-renders: {}   # 2 stations, 64 px, 3 variants, one seed, 10 iterations
  0.2-building-photogrammetry: {}
  0.3-room-photogrammetry-plain: {}
  1.1-room-photogrammetry-rich: {timing_frames: [20], timing_sequences: 2}  # exercises every matcher
  scenes: {sfm_frames: 60, sfm_size: 320, scenes: [chess, shopfacade, uni_office, uwa_lab_rich, westwing]}  # book: all 21
  # two crops a training frame, as the book's three: the code path of several crops runs in CI
  # (2.3's cost table once raised on it at book only)
  2.1-loss-formulations: {n_crops: 2}
  2.2-hyperparameters: {n_crops: 2}
  # the cost table's memory processes for the two methods every scene trains (make test's critical path)
  2.3-benchmark: {n_crops: 2, cost_methods: [posenet, proposed]}  # otherwise the notebook's defaults: 3 scenes, every method on one, 10 iterations
  4.1-refinement: {n_crops: 2}  # chapter 2.1's smoke networks (cached), 12 queries
  0.4-amcl-baseline: {}   # the notebooks' defaults: 3 frames/s, 160×120, 10 iterations, one task
  3.1-simple-paths: {}
  3.2-compound-paths: {}
  3.3-video-to-robot: {retrieval_places: 12}   # 1.1's smoke capture (cached), a 2-station scan, one start–goal pair
  your-own-room: {}   # three rendered walks of 15 frames, 40 iterations
