/* retargetd core, internal: the distance-input state of a retargeter
 * (rt_retarget.h "distance input"). Allocated with the retargeter. */
#ifndef RT_DIST_H
#define RT_DIST_H

#include "rt_retarget.h"

int rt_dist_state_init(rt_retargeter *r, rt_err *err);
void rt_dist_state_free(rt_retargeter *r);
/* forget the held measurements and the body frame */
void rt_dist_state_reset(rt_retargeter *r);

#endif
