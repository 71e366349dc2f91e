#include "rd_host.h"

#include <string.h>

int rd_host_shared(rd_daemon *d, const char *name,
                   int (*make)(rd_daemon *d, void **out, rt_err *err), void (*release)(void *p),
                   void **out, rt_err *err)
{
	int free_slot = -1;
	for (int i = 0; i < RD_MAX_SHARED; i++) {
		if (d->shared[i].name && !strcmp(d->shared[i].name, name)) {
			*out = d->shared[i].p;
			return 0;
		}
		if (!d->shared[i].name && free_slot < 0)
			free_slot = i;
	}
	if (free_slot < 0)
		return rt_err_set(err, RT_ERR_LIMIT, "more than %d shared states", RD_MAX_SHARED);
	void *p = NULL;
	int rc = make(d, &p, err);
	if (rc)
		return rc;
	d->shared[free_slot].name = name;
	d->shared[free_slot].p = p;
	d->shared[free_slot].release = release;
	*out = p;
	return 0;
}

void rd_host_release(rd_daemon *d)
{
	for (int i = 0; i < RD_MAX_SHARED; i++)
		if (d->shared[i].name) {
			d->shared[i].release(d->shared[i].p);
			d->shared[i].name = NULL;
		}
}
