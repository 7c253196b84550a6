// The laser stripe stage's shared header: points and polylines, methods and options, frame
// levels, the local fits, the cleaning and the extractor interface. Each part has its own header
// (stripe_polylines.h, stripe_methods.h, stripe_options.h, stripe_levels.h, stripe_local_fit.h,
// stripe_cleaning.h, stripe_extractor.h); this one includes them all.
#pragma once

#include "measure/stripe_cleaning.h"
#include "measure/stripe_extractor.h"
#include "measure/stripe_levels.h"
#include "measure/stripe_local_fit.h"
#include "measure/stripe_methods.h"
#include "measure/stripe_options.h"
#include "measure/stripe_polylines.h"
