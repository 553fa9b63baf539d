# Sinks: trainers, evaluators, scorers and writers.
kestrel_vision_plugin(kestrel_sinks
  SOURCES classifier_eval.cpp glvq_train.cpp image_writer.cpp jsonl.cpp track_score.cpp
          video_writer.cpp
  LINK opencv_imgcodecs opencv_videoio)
