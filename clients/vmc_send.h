/* retarget-send --vmc: a BVH take as a VMC Performer (vmc_send.c). */
#ifndef VMC_SEND_H
#define VMC_SEND_H

#include <stddef.h>

#include "rt_avatar.h"
#include "rt_skeleton.h"

typedef struct vmc_perf {
	const rt_skeleton *s;
	double to_m;
	int mirror_x; /* the skeleton faces +Z: X is negated for Unity, else Z */
	int nbones;
	char name[RT_HB_COUNT][32]; /* Unity's HumanBodyBones names */
	int joint[RT_HB_COUNT], pjoint[RT_HB_COUNT];
	double rest_off[RT_HB_COUNT][3]; /* from the humanoid parent, file units */
	void *addr;                      /* lo_address */
	long bundles;
} vmc_perf;

/* Unity's HumanBodyBones name of humanoid bone b (rt_avatar.h). */
void vmc_unity_name(int b, char *out, size_t cap);
/* Map s to the humanoid (name names it in errors) and make the address;
 * 0, or -1 with err. */
int vmc_perf_open(vmc_perf *p, const rt_skeleton *s, double m_per_unit, const char *host,
                  const char *port, const char *name, char *err, size_t ecap);
/* One bundle of frame (s's channels), /VMC/Ext/T = t seconds. */
int vmc_perf_send(vmc_perf *p, const double *frame, double t, char *err, size_t ecap);
void vmc_perf_close(vmc_perf *p);

#endif
