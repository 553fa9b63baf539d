# Sinks: trainers, evaluators, scorers, writers and links to a flight controller.
kestrel_vision_plugin(kestrel_sinks
  SOURCES classifier_eval.cpp detection_score.cpp glvq_train.cpp image_writer.cpp jsonl.cpp
          flight_score.cpp mavlink_out.cpp segmentation_score.cpp track_score.cpp
          video_writer.cpp
  LINK opencv_imgproc opencv_imgcodecs opencv_videoio kestrel_link)
