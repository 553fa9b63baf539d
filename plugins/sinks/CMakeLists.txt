# Sinks: trainers, evaluators, scorers, writers, a stereo calibration, links to a flight
# controller and a DDS publisher.
kestrel_vision_plugin(kestrel_sinks
  SOURCES classifier_eval.cpp dds_publish.cpp detection_score.cpp flight_score.cpp glvq_train.cpp
          image_writer.cpp jsonl.cpp mavlink_out.cpp segmentation_score.cpp stereo_calibrate.cpp
          track_score.cpp video_writer.cpp
  LINK opencv_imgproc opencv_imgcodecs opencv_videoio opencv_calib3d kestrel_link kestrel_dds)
