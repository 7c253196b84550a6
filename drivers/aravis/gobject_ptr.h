// RAII owners for GLib objects: a GObject reference and a GError.
#pragma once

#include <glib-object.h>

#include <utility>

namespace station::drivers::aravis {

// Owns one reference of a GObject-derived instance (ArvCamera, ArvStream, ArvBuffer, ...).
template <typename T>
class GObjectPtr {
 public:
  GObjectPtr() = default;
  // Takes over a reference the caller owns (a "transfer full" return value).
  explicit GObjectPtr(T* object) : object_(object) {}
  ~GObjectPtr() { reset(); }
  GObjectPtr(GObjectPtr&& other) noexcept : object_(std::exchange(other.object_, nullptr)) {}
  GObjectPtr& operator=(GObjectPtr&& other) noexcept {
    if (this != &other) {
      reset();
      object_ = std::exchange(other.object_, nullptr);
    }
    return *this;
  }
  GObjectPtr(const GObjectPtr&) = delete;
  GObjectPtr& operator=(const GObjectPtr&) = delete;

  void reset(T* object = nullptr) {
    if (object_ != nullptr) g_object_unref(object_);
    object_ = object;
  }
  T* get() const { return object_; }
  explicit operator bool() const { return object_ != nullptr; }

 private:
  T* object_ = nullptr;
};

// Owns a GError; pass out_param() to a GLib call and test the result.
class GErrorPtr {
 public:
  GErrorPtr() = default;
  ~GErrorPtr() { reset(); }
  GErrorPtr(const GErrorPtr&) = delete;
  GErrorPtr& operator=(const GErrorPtr&) = delete;

  GError** out_param() {
    reset();
    return &error_;
  }
  void reset() {
    if (error_ != nullptr) g_error_free(error_);
    error_ = nullptr;
  }
  GError* get() const { return error_; }
  explicit operator bool() const { return error_ != nullptr; }

 private:
  GError* error_ = nullptr;
};

}  // namespace station::drivers::aravis
