# Statistics of one frame pair (t, t+1) processed by rigidflow.
# Published on /rigidflow/stats, stamped with frame t's header stamp.

std_msgs/Header header               # frame t's stamp and optical frame
builtin_interfaces/Time stamp_next   # frame t+1's stamp

uint64 pair_index                    # index of the pair in the stream, from 0
uint32 points_used                   # sampled points that entered the pose refinement
uint32 inliers                       # points within the outlier gate at convergence
float32 rigid_ratio                  # fraction of frame-t pixels classified rigid
float32 residual_px                  # final robust reprojection residual, pixels
uint32 iterations                    # iterations the refinement ran
bool refined                         # false when the refinement failed and the initial pose was kept

string flow_source                   # dis | gt
string rigidity_source               # rtn | gt | none
string pose_source                   # refine | ransac
