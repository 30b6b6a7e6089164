//! Every end-to-end behaviour but trace propagation, one module (one file)
//! per behaviour, in one test binary: linking the whole stack once instead
//! of once per file keeps CI quick and its disk small. Trace propagation
//! installs the process-wide tracing subscriber, so it has its own binary.

mod act_round_trip;
mod bad_input;
mod edge_control_loop;
mod edge_real_drivers;
mod edge_reconnect;
mod edge_recording;
mod edge_safety;
mod edge_sim;
mod edge_stop;
mod edge_watchdog;
mod encoder_round_trip;
mod gateway_auth;
mod gateway_bad_input;
mod gateway_balancing;
mod gateway_forwards_joints;
mod gateway_late_replica;
mod gateway_model_agreement;
mod gateway_pose_track_start;
mod gateway_replica_restart;
mod gateway_session_queue;
mod gateway_session_stream;
mod metrics_endpoint;
mod model_bad_input;
mod model_startup;
mod parity_with_pytorch;
mod pointcloud_round_trip;
mod policy_batching;
mod policy_round_trip;
mod pose_bad_input;
mod pose_ingest;
mod pose_tracking;
mod shutdown;
mod tls;
